"""The grid preset end to end on a tiny dataset: derived resolution and step, it learns, renders
from the run (``anerf render``), and an interrupted + resumed fit equals the uninterrupted one."""

from __future__ import annotations

import json

import pytest
import torch

from anerf.cli import main
from anerf.config import config_from_dict, fit_preset
from anerf.data.prepare import MeshSource, PrepareOptions, prepare_object
from anerf.models.fields.grid_field import GridEncoding, GridField
from anerf.models.fields.encodings.vector_matrix import VMEncoding, vm_resolutions
from anerf.data.scene_data import load_scene_data
from anerf.models.nerf_model import FitSettings, NeRFModel
from anerf.train.fit import derive_settings, fit
from anerf.train.fitted import load_fitted_run, scene_of_run


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("chair16_grid")
    prepare_object(MeshSource("chair", chair_seed=3), out,
                   PrepareOptions(views=12, resolution=16, sampler="hemisphere", split=(0.75, 0.0, 0.25)))
    return out


def _tiny_config(iters: int = 30, encoding: str = "hash"):
    cfg = fit_preset("grid")
    cfg.grid.encoding = encoding
    cfg.iters, cfg.rays_per_batch, cfg.eval_every, cfg.log_every, cfg.checkpoint_every = iters, 256, 15, 5, 15
    cfg.field.view_dependent = True  # skip the data-driven test; exercises the direction head
    cfg.occupancy.warmup_steps = 8
    cfg.grid.num_levels, cfg.grid.base_resolution, cfg.grid.vm_scales = 4, 4, 3
    # every optional part on, so resuming has to restore all of it
    cfg.grid.c2f_steps, cfg.grid.c2f_start_levels = 20, 2
    cfg.grid.tv_weight, cfg.grid.sparsity_weight, cfg.grid.tv_vertices, cfg.grid.sparsity_points = 1e-3, 1e-3, 256, 256
    cfg.grid.distortion_weight = 1e-3
    cfg.final_renders = False
    return cfg


def test_grid_preset_derives_resolution_and_step_from_the_data(tiny_dataset):
    cfg = _tiny_config()
    data, _ = load_scene_data(tiny_dataset, max_test_views=1)
    derived = derive_settings(cfg, data)
    data = scene_of_run(data, derived)  # the box of the silhouettes' hull (scene_box "auto")
    extent = float((data.aabb[1] - data.aabb[0]).max())
    footprint = derived.pixel_footprint / derived.coord_scale
    res = derived.grid_resolution
    # the finest cell spans finest_cell_px footprints (rounded up to whole cells)
    assert extent / res <= cfg.grid.finest_cell_px * footprint < extent / (res - 1)
    assert derived.step_size == pytest.approx(cfg.grid.step_cells * extent / res)
    model = NeRFModel.from_settings(cfg, derived, data)
    assert isinstance(model.field, GridField) and model.settings.packed and model.occupancy is not None
    assert model.field.encoding.resolutions[-1] == res
    assert derived.grid_features == 2 == model.field.encoding.features_per_level  # "auto" in a box
    old = FitSettings.from_dict({k: v for k, v in derived.to_dict().items() if k != "grid_features"})  # a run from before "auto": its config's 2
    assert NeRFModel.from_settings(config_from_dict({**cfg.to_dict(), "grid": {**cfg.to_dict()["grid"],
                                  "features_per_level": 2}}), old, data).field.encoding.features_per_level == 2
    groups = model.param_groups(cfg)
    assert groups[0]["lr"] == cfg.grid.grid_lr and groups[0]["weight_decay"] == 0.0
    n_grid = sum(p.numel() for p in groups[0]["params"])
    assert n_grid == sum(t.numel() for t in model.field.encoding.tables)
    cfg.field.kind = "tree"
    with pytest.raises(ValueError, match="field.kind"):
        NeRFModel.from_settings(cfg, derived, data)


def test_grid_preset_fits_vm_factors_in_a_box_and_earlier_runs_keep_their_hash_grids(tiny_dataset):
    cfg = fit_preset("grid")
    data, _ = load_scene_data(tiny_dataset, max_test_views=1)
    derived = derive_settings(cfg, data)
    data = scene_of_run(data, derived)
    assert cfg.grid.encoding == "auto" and derived.grid_encoding == "vm"
    enc = NeRFModel.from_settings(cfg, derived, data).field.encoding
    assert isinstance(enc, VMEncoding) and enc.resolutions == vm_resolutions(cfg.grid.vm_scales,
                                                                            derived.grid_resolution)
    assert enc.out_dim == cfg.grid.vm_scales * 3 * cfg.grid.vm_components
    # a run from before "auto": no derived encoding, its config's (the dataclass default) "hash"
    old = FitSettings.from_dict({k: v for k, v in derived.to_dict().items() if k != "grid_encoding"})
    old_cfg = config_from_dict({**cfg.to_dict(), "grid": {k: v for k, v in cfg.to_dict()["grid"].items()
                                                          if k != "encoding"}})
    assert isinstance(NeRFModel.from_settings(old_cfg, old, data).field.encoding, GridEncoding)


def test_auto_occupancy_resolution_spans_cell_px_footprints(tiny_dataset):
    """occupancy.resolution "auto" (the grid preset): one cell spans cell_px pixel footprints (rounded up
    to whole cells), clamped to [auto_min_resolution, auto_max_resolution]; the model's grid has it."""
    data, _ = load_scene_data(tiny_dataset, max_test_views=1)
    cfg = _tiny_config()
    assert fit_preset("grid").occupancy.resolution == "auto"
    cfg.occupancy.cell_px, cfg.occupancy.auto_min_resolution = 1.0, 1  # no clamping at 16 px
    derived = derive_settings(cfg, data)
    data = scene_of_run(data, derived)
    extent = float((data.aabb[1] - data.aabb[0]).max())
    footprint = derived.pixel_footprint / derived.coord_scale
    res = derived.occupancy_resolution
    assert extent / res <= footprint < extent / (res - 1)
    assert NeRFModel.from_settings(cfg, derived, data).occupancy.resolution == res
    cfg.occupancy.auto_max_resolution = res - 3
    assert derive_settings(cfg, data).occupancy_resolution == res - 3
    cfg.occupancy.cell_px, cfg.occupancy.auto_min_resolution, cfg.occupancy.auto_max_resolution = 8.0, 32, 96
    assert derive_settings(cfg, data).occupancy_resolution == 32  # 16 px: 2 cells, clamped up
    cfg.occupancy.resolution = 20  # a number is taken as it is
    derived = derive_settings(cfg, data)
    assert derived.occupancy_resolution == 20 and NeRFModel.from_settings(cfg, derived, data).occupancy.resolution == 20
    preset = derive_settings(fit_preset("grid"), data)
    assert preset.distortion_weight == 0.0 and preset.sparsity_weight == 1e-3  # "auto" in a box
    cfg.occupancy.resolution = "fine"
    with pytest.raises(ValueError, match="occupancy.resolution"):
        cfg.validate()


@pytest.mark.parametrize("encoding", ["hash", "vm"])
def test_grid_fit_learns_and_renders(tiny_dataset, tmp_path, encoding):
    run = tmp_path / "run"
    cfg = _tiny_config(30, encoding)
    cfg.final_renders = True
    cfg.adam_betas = (0.9, 0.99)
    fit(tiny_dataset, run, cfg, progress=False)
    saved = torch.load(run / "checkpoints" / "latest.pt", weights_only=False)
    assert all(tuple(g["betas"]) == (0.9, 0.99) for g in saved["optim"]["param_groups"])
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert lines[-1]["step"] == 30 and lines[-1]["train_loss"] < lines[0]["train_loss"]
    assert lines[-1]["samples_per_ray"] < 64
    assert config_from_dict(json.loads((run / "config.json").read_text())["config"]).to_dict() == cfg.to_dict()
    assert (run / "renders/test_000.png").is_file() and (run / "samples/orbit.gif").is_file()
    out = tmp_path / "r"
    assert main(["render", str(run), "--orbit", "--frames", "2", "--out", str(out)]) == 0
    assert (out / "rgb_001.png").is_file() and (out / "depth_001.npy").is_file()


@pytest.mark.parametrize("encoding", ["hash", "vm"])
def test_interrupted_grid_fit_resumes_to_the_uninterrupted_result(tiny_dataset, tmp_path, encoding):
    full = fit(tiny_dataset, tmp_path / "full", _tiny_config(30, encoding), progress=False)

    class Interrupt(Exception):
        pass

    def stop_at_20(rec):
        if rec["step"] == 20:  # after the checkpoint of step 15, before the one of step 30
            raise Interrupt

    with pytest.raises(Interrupt):
        fit(tiny_dataset, tmp_path / "cut", _tiny_config(30, encoding), progress=False, on_log=stop_at_20)
    assert torch.load(tmp_path / "cut/checkpoints/latest.pt", weights_only=False)["step"] == 15
    resumed = fit(tiny_dataset, tmp_path / "cut", _tiny_config(30, encoding), progress=False)
    assert resumed["test_psnr"] == full["test_psnr"] and resumed["train_loss"] == full["train_loss"]
    a = torch.load(tmp_path / "full/checkpoints/latest.pt", weights_only=False)
    b = torch.load(tmp_path / "cut/checkpoints/latest.pt", weights_only=False)
    assert a["step"] == b["step"] == 30
    assert a["model"].keys() == b["model"].keys()
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert float(a["model"]["field.encoding.progress"]) == 1.0  # c2f finished and saved


def test_cli_grid_preset(tiny_dataset, tmp_path, capsys):
    run = tmp_path / "cli"
    assert main(["fit", str(tiny_dataset), "--preset", "grid", "--out", str(run), "--iters", "5",
                 "--eval-every", "5", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["step"] == 5 and "grid_resolution" in out["derived"]


def test_auto_scene_box_is_the_silhouettes_hull_box(tiny_dataset):
    """scene_box "auto": a box inside the file's, smaller, that every silhouette pixel's ray hits (the
    object lies inside it); the run's rays and grids live in it."""
    from anerf.geometry import intersect_aabb

    data, _ = load_scene_data(tiny_dataset, max_test_views=1)
    cfg = _tiny_config()
    assert fit_preset("grid").scene_box == "file"
    assert derive_settings(cfg, data).scene_box is None
    cfg.scene_box = "auto"
    derived = derive_settings(cfg, data)
    box = torch.tensor(derived.scene_box)
    assert (box[0] >= data.aabb[0]).all() and (box[1] <= data.aabb[1]).all()
    assert (box[1] - box[0]).prod() < (data.aabb[1] - data.aabb[0]).prod()  # 16 px: pixels carve coarsely
    o, d, _, _ = data.rays(data.train)
    _, _, hit = intersect_aabb(o, d, box[0], box[1])
    assert hit[data.train_masks.reshape(-1)].all()
    scene = scene_of_run(data, derived)
    assert torch.equal(scene.aabb, box) and torch.allclose(scene.scene_center, box.mean(0))
    model = NeRFModel.from_settings(cfg, derived, scene)
    assert torch.equal(model.occupancy.aabb_min, box[0]) and torch.equal(model.field.encoding.aabb_max, box[1])
    cfg.scene_box = "tight"
    with pytest.raises(ValueError, match="scene_box"):
        cfg.validate()


def test_hull_prior_keeps_the_occupancy_grid_inside_the_silhouettes_hull(tiny_dataset, tmp_path):
    """occupancy.prior "hull" (the grid preset): the occupancy grid of a run never marks a cell outside
    the visual hull of the training silhouettes, and the run's checkpoint restores the prior."""
    from anerf.geometry.visual_hull import visual_hull
    from anerf.train.fitted import load_fitted_run

    assert fit_preset("grid").occupancy.prior == "hull" and fit_preset("fast").occupancy.prior == "box"
    run = tmp_path / "hull"
    fit(tiny_dataset, run, _tiny_config(10), progress=False)
    fitted = load_fitted_run(run)
    occ = fitted.model.occupancy
    box = torch.stack([occ.aabb_min, occ.aabb_max])
    assert torch.equal(occ.prior, visual_hull(fitted.data.train, fitted.data.train_masks, box, occ.resolution))
    assert not occ.prior.all() and occ.binaries.any() and not occ.binaries[~occ.prior].any()
    cfg = _tiny_config(10)
    cfg.occupancy.prior = "box"
    fit(tiny_dataset, tmp_path / "box", cfg, progress=False)
    assert load_fitted_run(tmp_path / "box").model.occupancy.prior.all()
    cfg.occupancy.prior = "mask"
    with pytest.raises(ValueError, match="occupancy.prior"):
        cfg.validate()


def test_budget_lr_decay_ends_every_run_ten_times_lower(tiny_dataset, tmp_path):
    """lr_decay "budget": lr * 0.1 ** min(step / lr_decay_steps, fraction of the run done), the fraction by
    iterations or by training time: a run longer than lr_decay_steps stretches the decay over its length."""
    cfg = _tiny_config(iters=20)
    cfg.lr_decay, cfg.eval_every, cfg.checkpoint_every = "budget", 10**6, 10**6
    cfg.lr_decay_steps = 10  # shorter than the run: the run's 20 steps decide
    cfg.minutes = 600.0  # far away: the iterations decide
    fit(tiny_dataset, tmp_path / "iters", cfg, progress=False)
    logged = [json.loads(x) for x in (tmp_path / "iters" / "metrics.jsonl").read_text().splitlines()]
    logged = [r for r in logged if "lr" in r]
    assert [r["step"] for r in logged] == [5, 10, 15, 20]
    for r in logged:
        assert r["lr"] == pytest.approx(cfg.lr * 0.1 ** (r["step"] / 20), rel=1e-6)
    cfg = _tiny_config(iters=20)
    cfg.lr_decay, cfg.iters, cfg.minutes, cfg.log_every = "budget", None, 3.0 / 60.0, 1  # 3 s of training
    cfg.lr_decay_steps = 1
    cfg.eval_every = cfg.checkpoint_every = 10**6
    fit(tiny_dataset, tmp_path / "time", cfg, progress=False)
    logged = [json.loads(x) for x in (tmp_path / "time" / "metrics.jsonl").read_text().splitlines()]
    lrs = [r["lr"] for r in logged if "lr" in r]
    assert len(lrs) > 5 and all(b < a for a, b in zip(lrs, lrs[1:]))  # falls with the clock
    # the last step started before the 3 s were up: its lr lies between 10x lower and one step's share above
    before = logged[-2]
    assert cfg.lr * 0.1 <= lrs[-1] <= cfg.lr * 0.1 ** ((before["seconds"] - 0.001) / 3.0)  # seconds: rounded to ms
    # a run shorter than lr_decay_steps keeps the step rule
    cfg = _tiny_config(iters=20)
    cfg.lr_decay, cfg.lr_decay_steps, cfg.eval_every, cfg.checkpoint_every = "budget", 40, 10**6, 10**6
    fit(tiny_dataset, tmp_path / "short", cfg, progress=False)
    logged = [json.loads(x) for x in (tmp_path / "short" / "metrics.jsonl").read_text().splitlines()]
    assert logged[-1]["step"] == 20 and logged[-1]["lr"] == pytest.approx(cfg.lr * 0.1 ** 0.5, rel=1e-6)
    # lr_decay_rate: the factor of the whole decay (nerf-pytorch's decay_rate), here 100x by the run's end
    cfg = _tiny_config(iters=20)
    cfg.lr_decay, cfg.lr_decay_steps, cfg.lr_decay_rate = "budget", 10, 0.01
    cfg.eval_every = cfg.checkpoint_every = 10**6
    fit(tiny_dataset, tmp_path / "rate", cfg, progress=False)
    logged = [json.loads(x) for x in (tmp_path / "rate" / "metrics.jsonl").read_text().splitlines()]
    assert [r["lr"] for r in logged] == pytest.approx([cfg.lr * 0.01 ** (s / 20) for s in (5, 10, 15, 20)], rel=1e-6)


def test_alpha_background_random_trains_over_random_colours_and_evaluates_over_white(tiny_dataset, tmp_path):
    """``alpha_background = "random"`` with the "auto" background: a random colour per training ray for images
    with alpha (the run records "random"), white for evaluation. Every preset keeps white (the 64 px chair
    loses 1.9 dB with random colours)."""
    assert all(fit_preset(p).alpha_background == "white" for p in ("grid", "fast", "vanilla"))
    run = tmp_path / "run"
    cfg = _tiny_config(10)
    cfg.alpha_background = "random"
    summary = fit(tiny_dataset, run, cfg, progress=False)
    assert json.loads((run / "config.json").read_text())["background"] == "random"
    fitted = load_fitted_run(run)
    assert fitted.background.kind == "random"
    # evaluation composites over white: the PSNR the run reports is the one against white targets
    from anerf.data.background import Background
    from anerf.eval.metrics import psnr
    from anerf.train.fitted import render_views

    rgb, _, _ = render_views(fitted.model, fitted.data.test, fitted.data, fitted.background, 4096)
    white = Background("white").composite_targets(fitted.data.test_rgb)[..., :3]
    assert float(psnr(rgb, white).mean()) == pytest.approx(summary["test_psnr"], abs=1e-3)
