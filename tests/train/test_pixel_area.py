"""Which training rays a fit draws, and how it renders a pixel: rays through random points of their pixels
(``pixel_jitter``), evaluation renders that average ``s x s`` sub-pixel rays (``eval_supersample``, the box
filter of a downscaled image), and rays drawn only where the occupancy prior can be seen (``ray_region``)."""

from __future__ import annotations

import json

import pytest
import torch

from anerf.cli import main
from anerf.config import fit_preset
from anerf.data.background import Background
from anerf.data.scene_data import load_scene_data
from anerf.eval.metrics import psnr
from anerf.train.fit import fit, training_ray_region
from anerf.train.fitted import load_fitted_run, render_views


def _tiny_config(iters: int = 20):
    cfg = fit_preset("grid")
    cfg.iters, cfg.rays_per_batch, cfg.eval_every, cfg.log_every, cfg.checkpoint_every = iters, 256, 10, 5, 10
    cfg.occupancy.warmup_steps = 4
    cfg.grid.num_levels, cfg.grid.base_resolution = 4, 4
    cfg.final_renders = False
    return cfg


def _pixel_of(data, view: torch.Tensor, origins: torch.Tensor, directions: torch.Tensor) -> torch.Tensor:
    """Where a point 2 units down each ray projects in its own camera ``(R, 2)`` (an independent way back)."""
    points = (origins + 2.0 * directions).double()
    cams = data.train[view]
    uv, _ = cams.project(points[:, None])
    return uv[:, 0]


def test_jittered_training_rays_pass_through_the_offset_point_of_their_pixel(tiny_scene):
    data, _ = load_scene_data(tiny_scene)
    h, w = data.train.height, data.train.width
    g = torch.Generator().manual_seed(0)
    idx = torch.randint(0, len(data.train) * h * w, (64,), generator=g)
    offset = torch.rand(64, 2, generator=g) - 0.5
    o, d, n, f = (t.float() for t in data.train_rays_at(idx, offset))
    view, pixel = idx // (h * w), idx % (h * w)
    expected = torch.stack([pixel % w, pixel // w], -1).double() + offset.double()
    assert torch.allclose(_pixel_of(data, view, o, d), expected, atol=1e-4)
    assert torch.allclose(d.norm(dim=-1), torch.ones(64), atol=1e-6)
    assert bool((f >= n).all()) and bool((f > n).any())
    # no offset: exactly the rays of the whole images that a run without jitter draws from
    o0, d0, n0, f0 = (t.float() for t in data.train_rays_at(idx, torch.zeros(64, 2)))
    ref = [t[idx].float() for t in data.rays(data.train)]
    for got, want in zip((o0, d0, n0, f0), ref):
        assert torch.allclose(got, want, atol=1e-6)


def test_offset_free_training_rays_match_the_ndc_rays_of_whole_images(shared_data):
    data, _ = load_scene_data(shared_data / "llff_fern")
    h, w = data.train.height, data.train.width
    idx = torch.tensor([0, 17, w * h - 1, 3 * w * h + 5 * w + 7])
    ref = [t[idx] for t in data.rays(data.train)]
    got = [t.to(ref[0].dtype) for t in data.train_rays_at(idx, torch.zeros(len(idx), 2))]
    for a, b in zip(got, ref):
        assert torch.allclose(a, b, atol=1e-6)


def test_supersampled_render_is_the_mean_of_its_sub_pixel_rays(tiny_scene, tmp_path):
    run = tmp_path / "run"
    fit(tiny_scene, run, _tiny_config(10), progress=False)
    fitted = load_fitted_run(run, "latest")
    model, data, bg = fitted.model, fitted.data, fitted.background
    cams = data.test[torch.arange(1)]
    h, w = cams.height, cams.width
    one, depth1, _ = render_views(model, cams, data, bg, 4096)
    two, depth2, spr = render_views(model, cams, data, bg, 4096, supersample=2)
    assert one.shape == two.shape == (1, h, w, 3) and depth2.shape == (1, h, w)
    # reference: the four rays a quarter pixel from each pixel centre, rendered one set at a time
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    centres = torch.stack([u, v], -1).reshape(1, -1, 2)
    mean = torch.zeros(h * w, 3, dtype=torch.float64)
    white = torch.ones(3)
    with torch.no_grad():
        for dx in (-0.25, 0.25):
            for dy in (-0.25, 0.25):
                o, d, n, f = data.rays(cams, centres + torch.tensor([dx, dy], dtype=torch.float64))
                mean += model.render(o.float(), d.float(), n.float(), f.float(), white, training=False)["rgb"].double()
    expected = (mean / 4).reshape(1, h, w, 3).clamp(0, 1).float()
    assert torch.allclose(two, expected, atol=1e-5)
    assert not torch.allclose(one, two, atol=1e-3)  # the sub-pixel rays see other points of the chair
    with pytest.raises(ValueError, match="supersample"):
        render_views(model, cams, data, bg, 4096, supersample=0)


def test_fit_with_pixel_jitter_reports_the_supersampled_psnr_and_eval_can_change_it(tiny_scene, tmp_path, capsys):
    run = tmp_path / "run"
    cfg = _tiny_config(20)
    cfg.pixel_jitter, cfg.eval_supersample = True, 2
    summary = fit(tiny_scene, run, cfg, progress=False)
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert lines[-1]["step"] == 20 and lines[-1]["train_loss"] < lines[0]["train_loss"]
    fitted = load_fitted_run(run, "latest")
    target = Background("white").composite_targets(fitted.data.test_rgb)[..., :3]
    rgb, _, _ = render_views(fitted.model, fitted.data.test, fitted.data, fitted.background, 4096, 2)
    assert float(psnr(rgb, target).mean()) == pytest.approx(summary["test_psnr"], abs=1e-4)
    report = tmp_path / "eval.json"
    assert main(["eval", str(run), "--supersample", "1", "--json", str(report)]) == 0
    got = json.loads(report.read_text())
    rgb1, _, _ = render_views(fitted.model, fitted.data.test, fitted.data, fitted.background, 4096, 1)
    assert got["supersample"] == 1
    assert got["psnr"] == pytest.approx(float(psnr(rgb1, target).mean()), abs=1e-4)


def test_eval_supersample_must_be_a_whole_number_of_at_least_one():
    cfg = fit_preset("grid")
    cfg.eval_supersample = 0
    with pytest.raises(ValueError, match="eval_supersample"):
        cfg.validate()


def test_ray_region_prior_draws_only_rays_that_can_meet_the_prior_and_the_rest_render_background(tiny_scene,
                                                                                              tmp_path):
    run = tmp_path / "run"
    cfg = _tiny_config(20)
    cfg.ray_region = "prior"
    fit(tiny_scene, run, cfg, progress=False)
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert lines[-1]["train_loss"] < lines[0]["train_loss"]
    fitted = load_fitted_run(run, "latest")
    model, data = fitted.model, fitted.data
    assert not bool(model.occupancy.prior.all())  # the hull narrowed it
    region, share = training_ray_region(cfg, model, data)
    total = len(data.train) * data.train.height * data.train.width
    assert 0.05 < share < 0.95 and share == pytest.approx(len(region) / total)
    assert all(rec["ray_region_share"] == pytest.approx(share) for rec in lines)
    # every ray left out meets no cell the prior allows: no sample, the background exactly, no gradient
    outside = torch.ones(total, dtype=torch.bool)
    outside[region] = False
    o, d, n, f = (t[outside] for t in data.rays(data.train))
    white = torch.ones(3)
    res = model.render(o, d, n, f, white, generator=torch.Generator().manual_seed(0), training=True)
    assert float(res["samples_evaluated"]) == 0
    assert torch.equal(res["rgb"], white.expand_as(res["rgb"]))
    targets = Background("white").composite_targets(data.train_rgb)[..., :3].reshape(-1, 3)[outside]
    assert torch.equal(targets, torch.ones_like(targets))  # their targets are background too: zero loss
    cfg.ray_region = "all"
    assert training_ray_region(cfg, model, data) == (None, 1.0)
