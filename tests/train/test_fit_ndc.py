"""Grid fits of forward-facing (LLFF) scenes in NDC, the paper's LLFF split and the cost of evaluation.

* the split: every 8th view held out (fern: views 0, 8, 16 of 20), the held-out images are those files;
* the grid preset in NDC: box of the training rays, resolution from the pixel footprint, marching step
  from the parallax between neighbouring views (each checked against its own computation here);
* evaluation of N views renders exactly N views' rays (once), and the final renders reuse them.
"""

from __future__ import annotations

import math
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from tiny_data import make_llff_scene

from anerf.config import fit_preset
from anerf.data.scene_data import load_scene_data
from anerf.models.nerf_model import NeRFModel
from anerf.train.fit import derive_settings, fit


@pytest.fixture(scope="module")
def llff_scene(tmp_path_factory) -> Path:
    return make_llff_scene(tmp_path_factory.mktemp("llff") / "scene")


def test_fern_split_is_the_papers(shared_data):
    """Every 8th view held out, as NeRF does for LLFF: fern's views 0, 8, 16 of 20 are the test views."""
    fern = shared_data / "llff_fern"
    data, background = load_scene_data(fern)
    assert background == "none" and data.kind == "llff"
    assert (len(data.train), len(data.test)) == (17, 3)
    files = sorted((fern / "images_8").iterdir())
    assert len(files) == 20
    for k, view in enumerate((0, 8, 16)):
        img = torch.from_numpy(iio.imread(files[view])[..., :3].astype(np.float32) / 255)
        torch.testing.assert_close(data.test_rgb[k], img, rtol=0, atol=1e-6)
    train_first = torch.from_numpy(iio.imread(files[1])[..., :3].astype(np.float32) / 255)
    torch.testing.assert_close(data.train_rgb[0], train_first, rtol=0, atol=1e-6)
    limited, _ = load_scene_data(fern, max_test_views=2)
    assert len(limited.test) == 2 and len(limited.train) == 17  # the views asked for, nothing else


def test_grid_preset_in_ndc_derives_box_resolution_and_step(llff_scene):
    data, _ = load_scene_data(llff_scene)
    cfg = fit_preset("grid")
    derived = derive_settings(cfg, data)
    box = torch.tensor(derived.ndc_aabb)
    assert box[0, 2] == -1.0 and box[1, 2] == 1.0
    o, d, near, far = data.rays(data.train)
    ends = torch.cat([o, o + d])
    assert (ends >= box[0] - 1e-6).all() and (ends <= box[1] + 1e-6).all()
    footprint = 2.0 / max(data.train.width, data.train.height)
    extent = float((box[1] - box[0]).max())
    assert derived.grid_resolution == max(math.ceil(extent / (cfg.grid.finest_cell_px * footprint) - 1e-6),
                                             cfg.grid.base_resolution)
    # parallax step: cameras 0.2 apart along x and 0.1 along y -> nearest neighbour 0.1 (bd_factor scaled)
    scale = 1.0 / (2.0 * 0.75)
    f = 10.0
    b = 0.1 * scale
    parallax = cfg.grid.ndc_parallax_px * 2.0 / (f * b) / 2.0
    cell = 2.0 / derived.grid_resolution / 2.0
    assert derived.step_size == pytest.approx(max(parallax, cell), rel=1e-6)
    model = NeRFModel.from_settings(cfg, derived, data)
    assert model.settings.occupancy and model.settings.packed
    # NDC: the scene fills its box, so "auto" keeps the coarsest occupancy grid allowed
    assert derived.occupancy_resolution == cfg.occupancy.auto_min_resolution == model.occupancy.resolution
    assert cfg.grid.distortion_weight == "auto" and derived.distortion_weight == 0.01  # NDC: on
    assert cfg.grid.sparsity_weight == "auto" and derived.sparsity_weight == 0.0  # NDC: off
    assert model.sparsity_weight == 0.0 and model.regularization(cfg, torch.Generator()) is None
    assert cfg.grid.features_per_level == "auto" and derived.grid_features == 4  # NDC: wider table rows
    assert model.field.encoding.features_per_level == 4 and model.field.encoding.tables[-1].shape[-1] == 4
    assert cfg.grid.encoding == "auto" and derived.grid_encoding == "hash"  # NDC: the hash grids
    torch.testing.assert_close(model.occupancy.aabb_min, box[0])
    torch.testing.assert_close(model.field.encoding.aabb_max, box[1])
    # the MLP presets keep hierarchical sampling in NDC (no box)
    fast = derive_settings(fit_preset("fast"), data)
    assert fast.ndc_aabb is None and fast.num_importance > 0


def test_evaluation_renders_exactly_the_views_asked_for(llff_scene, tmp_path, monkeypatch):
    """eval_views = 2 of the 3 held-out views: each evaluation renders 2 x H x W rays, once; the final
    test renders reuse the last evaluation (only the orbit preview renders more)."""
    rendered: list[int] = []
    original = NeRFModel.render

    def counting(self, origins, *args, **kwargs):
        if not kwargs.get("training", True):
            rendered.append(int(origins.shape[0]))
        return original(self, origins, *args, **kwargs)

    monkeypatch.setattr(NeRFModel, "render", counting)
    cfg = fit_preset("grid")
    cfg.iters, cfg.eval_every, cfg.log_every, cfg.rays_per_batch = 4, 2, 2, 64
    cfg.eval_views = 2
    summary = fit(llff_scene, tmp_path / "run", cfg, progress=False, tensorboard=False)
    h, w = 9, 12
    evals = [r for r in map(__import__("json").loads, (tmp_path / "run" / "metrics.jsonl").read_text().splitlines())
             if "test_psnr" in r]
    assert [r["step"] for r in evals] == [2, 4]
    assert all(r["eval_seconds"] >= 0 for r in evals)
    orbit = rendered[len(evals):]
    assert rendered[:len(evals)] == [2 * h * w] * len(evals)
    scale = min(1.0, 128 / max(w, h))
    assert sum(orbit) == 24 * round(h * scale) * round(w * scale)  # the orbit GIF, not the test views again
    assert sorted(p.name for p in (tmp_path / "run" / "renders").iterdir()) == [
        "test_000.png", "test_000_depth.png", "test_001.png", "test_001_depth.png"]
    assert math.isfinite(summary["test_psnr"])


def test_auto_preset_is_the_grid_for_llff(llff_scene):
    from anerf.commands.fit import resolve_preset

    assert resolve_preset("auto", llff_scene) == "grid"
    assert resolve_preset("fast", llff_scene) == "fast"


def test_ndc_grid_run_reloads_and_renders_as_it_was_evaluated(llff_scene, tmp_path):
    """The checkpoint of an NDC grid run (box in derived.ndc_aabb) rebuilds the same model: a test view
    rendered from the reloaded run equals the final render written at the end of training."""
    from anerf.train.fitted import load_fitted_run, render_views

    cfg = fit_preset("grid")
    cfg.iters, cfg.eval_every, cfg.log_every, cfg.rays_per_batch, cfg.eval_views = 3, 3, 3, 64, 1
    fit(llff_scene, tmp_path / "run", cfg, progress=False, tensorboard=False)
    run = load_fitted_run(tmp_path / "run", checkpoint="latest", max_test_views=1)
    assert run.derived.ndc_aabb is not None and run.model.occupancy is not None
    rgb, _, _ = render_views(run.model, run.data.test, run.data, run.background, run.config.render_chunk)
    written = torch.from_numpy(iio.imread(tmp_path / "run" / "renders" / "test_000.png").astype(np.float32) / 255)
    torch.testing.assert_close(rgb[0], written, rtol=0, atol=0.5 / 255 + 1e-6)


def test_sparse_llff_views_come_from_the_training_split_only(llff_scene):
    full, _ = load_scene_data(llff_scene)
    sparse, _ = load_scene_data(llff_scene, train_views=3)
    keep = [round(i * (len(full.train) - 1) / 2) for i in range(3)]
    assert torch.equal(sparse.train.c2w, full.train.c2w[keep])
    assert torch.equal(sparse.test.c2w, full.test.c2w)  # the held-out views do not move
