"""Supervised NeRF fitting: ``anerf fit DATA --preset fast|vanilla --out RUN``.

Reads Blender / nerfstudio data (NeRF-Synthetic or ours) or LLFF data (NDC rays for
forward-facing scenes), fits a radiance field by photometric MSE on random rays, evaluates
test PSNR / SSIM, and writes ``RUN/config.json``, ``RUN/metrics.jsonl``, ``RUN/checkpoints/``
(atomic ``latest.pt`` / ``best.pt``; a rerun resumes), ``RUN/renders/`` and ``RUN/samples/``.

What the data decides ("auto" in :class:`~anerf.config.FitConfig`):

* bounds: the scene box of the transforms file (``aabb``) or +-1.5 (NeRF-Synthetic, as
  nerfstudio); per-ray near / far from the box; rays that miss it get background only;
  LLFF: NDC, ``[0, 1]``; with ``scene_box = "auto"`` (an option; it coarsens the grids) and alpha in the
  images, the box of the visual hull of the training silhouettes inside the file's box
  (:func:`scene_box_from_silhouettes`; lego: 1.5 x 2.5 x 1.8 instead of 3^3, ``derived.scene_box``);
* occupancy prior (``occupancy.prior = "hull"``, the ``grid`` preset): on data with alpha the occupancy
  grid never evaluates nor marks a cell outside the visual hull of the training silhouettes, so it starts
  from the hull instead of the whole box (64 px chair: 35.3 instead of 28.4 dB after 10 s, the same 38.2 after 3 min);
* background: white when the images have an alpha channel (composited into the targets),
  else none;
* PE bands: the highest band whose period spans two pixel footprints at the nearest object
  distance (:func:`anerf.models.fields.encodings.positional.auto_num_bands`);
* view dependence: off when the dataset has depth maps and the colours of the same surface
  point agree across views (median difference < 1/100), on otherwise;
* marching step (occupancy mode): ``step_ratio`` x the pixel footprint;
* occupancy grid (``occupancy.resolution = "auto"``, the ``grid`` preset): one cell spans
  ``occupancy.cell_px`` pixel footprints, within ``[auto_min_resolution, auto_max_resolution]``
  cells per axis (lego 200 px: 73, 41 in its hull box; the 64 px chair: 32); in NDC the minimum (the scene fills its box);
* distortion loss (``grid.distortion_weight = "auto"``, the ``grid`` preset): 0.01 in NDC, 0 in a box;
* sparsity term (``grid.sparsity_weight = "auto"``, the ``grid`` preset): 1e-3 in a box, 0 in NDC;
* features per grid level (``grid.features_per_level = "auto"``, the ``grid`` preset): 4 in NDC, 2 in a box
  (:func:`anerf.models.nerf_model.grid_features_per_level`, ``derived.grid_features``);
* grid encoding (``grid.encoding = "auto"``): TensoRF's vector-matrix factors in a box, the hash grids in NDC
  (:func:`anerf.models.nerf_model.grid_encoding_kind`, ``derived.grid_encoding``);
* sampling without a scene box (NDC) for an MLP field: the occupancy preset switches to
  hierarchical sampling (2/3 of the stratified budget coarse, 4/3 fine);
* grid field (``field.kind = "grid"``, the ``grid`` preset): the finest grid resolution makes
  one cell ``grid.finest_cell_px`` pixel footprints across, and the marching step is
  ``grid.step_cells`` finest cells; samples are packed (:mod:`anerf.models.rendering.packed`). On LLFF
  data the grids, the occupancy grid and the marching live in NDC, where the frustum is a box
  (DVGO v2, Plenoxels): the box of the training rays over ``t in [0, 1]``
  (:func:`anerf.geometry.ndc_box`, ``derived.ndc_aabb``), the footprint ``2 / max(W, H)``;
  depth needs less resolution than the image plane, so the step in ``t`` moves a point
  ``grid.ndc_parallax_px`` pixels between neighbouring training views (:func:`ndc_parallax_step`),
  at least one finest cell along NDC z.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from anerf.config import FitConfig, config_from_dict
from anerf.data.background import Background
from anerf.data.scene_data import SceneData, load_scene_data
from anerf.geometry import Cameras
from anerf.io import atomic_save_image
from anerf.models.nerf_model import FitSettings, NeRFModel, compile_fields, grid_encoding_kind, grid_features_per_level
from anerf.models.rendering.packed import distortion_loss_packed
from anerf.train.divergence import check_step_finite
from anerf.train.fitted import render_views, scene_of_run
from anerf.train.loop import TrainingLoop
from anerf.train.run_folder import RunFolder

__all__ = ["fit", "derive_settings", "ndc_parallax_step", "scene_box_from_silhouettes"]


def _view_dependence_from_data(data: SceneData) -> bool:
    """Off when the dataset's depth maps show the same surface point with the same colour in all views."""
    if data.depth_dir is None:
        return True
    from anerf.eval.dataset_check import needs_view_dependence

    return needs_view_dependence(data.depth_dir)


def ndc_parallax_step(data: SceneData, pixels: float, ndc_near: float = 1.0) -> float:
    """The NDC marching step (in ``t``, ``dz_ndc / dt = 2``) that moves a point ``pixels`` pixels
    between neighbouring training views.

    A point at depth ``z`` seen by two cameras ``b`` apart (across the viewing direction) shifts
    ``f b / z`` pixels between them; NDC depth is ``1 - 2 n / z``, so a change ``dz_ndc`` shifts it
    by ``f b dz_ndc / (2 n)`` pixels at every depth. ``b``: the median over training cameras of the
    lateral distance to the nearest other one (the parallax novel views between them see);
    ``f``: the focal length in pixels; ``n``: the NDC near plane.
    """
    c = data.train.c2w[:, :3, 3].double()
    if len(c) < 2:
        raise ValueError(f"{data.source}: NDC marching needs at least 2 training views to measure parallax")
    lateral = (c[:, None, :2] - c[None, :, :2]).norm(dim=-1).fill_diagonal_(math.inf)
    b = float(lateral.min(1).values.median())
    if not b > 0:
        raise ValueError(f"{data.source}: training cameras share their position; no parallax to derive an NDC step")
    f = float(data.train.intrinsics.fx[0])
    return pixels * 2.0 * ndc_near / (f * b) / 2.0


def scene_box_from_silhouettes(config: FitConfig, data: SceneData) -> torch.Tensor | None:
    """The scene box ``(2, 3)`` of ``config.scene_box = "auto"`` on data with alpha: the box of the
    visual hull of the training silhouettes (:func:`anerf.geometry.visual_hull`, ``hull_resolution``
    cells per axis over the file's box), one hull cell wider on every side and inside the file's box;
    ``None`` (keep the file's box) for ``"file"``, data without alpha, LLFF, or an empty hull."""
    masks = data.train_masks
    if config.scene_box != "auto" or data.aabb is None or masks is None:
        return None
    from anerf.geometry.visual_hull import box_of_cells, visual_hull

    hull = visual_hull(data.train, masks, data.aabb, config.hull_resolution)
    box = box_of_cells(hull, data.aabb[0].double(), data.aabb[1].double(), pad_cells=1.0)
    return None if box is None else torch.stack(box).float()


def derive_settings(config: FitConfig, data: SceneData) -> FitSettings:
    """Resolve the "auto" values from the data."""
    from anerf.geometry import pixel_footprint
    from anerf.models.fields.encodings.positional import auto_num_bands

    hull_box = scene_box_from_silhouettes(config, data)
    if hull_box is not None:
        data = data.with_box(hull_box)
    if data.kind == "llff":
        footprint = 2.0 / max(data.train.width, data.train.height)  # NDC spans [-1, 1]
        coord_scale = 1.0
    else:
        coord_scale = 1.0 / float(data.aabb.abs().max())
        footprint = pixel_footprint(data.train, data.scene_center, data.scene_radius, coord_scale=coord_scale)
    pos_bands = config.field.pos_bands
    if pos_bands == "auto":
        pos_bands = auto_num_bands(footprint)
    view_dep = config.field.view_dependent
    if view_dep == "auto":
        view_dep = _view_dependence_from_data(data)
    step = config.occupancy.step_ratio * footprint / coord_scale  # world units
    grid_resolution, box, ndc_aabb = None, data.aabb, None
    if config.field.kind == "grid" and data.aabb is None:
        # NDC (forward-facing): the frustum is a box -- the one that holds every training ray whole
        from anerf.geometry import ndc_box

        o, d, _, _ = data.rays(data.train)
        box = ndc_box(o, d)
        ndc_aabb = box.tolist()
    if config.field.kind == "grid" and box is not None:
        g = config.grid
        extent = float((box[1] - box[0]).max())
        grid_resolution = g.finest_resolution
        if grid_resolution == "auto":
            cell = g.finest_cell_px * footprint / coord_scale
            grid_resolution = min(max(math.ceil(extent / cell - 1e-6), g.base_resolution), g.max_resolution)
        grid_resolution = int(grid_resolution)
        step = g.step_cells * extent / grid_resolution
        if ndc_aabb is not None:
            # NDC rays cross z in [-1, 1] as t runs over [0, 1] (dz/dt = 2); depth needs less resolution
            # than the image plane: one step moves a point ndc_parallax_px pixels between neighbouring views
            cell_t = g.step_cells * float(box[1, 2] - box[0, 2]) / grid_resolution / 2.0
            step = max(cell_t, ndc_parallax_step(data, g.ndc_parallax_px))
    occupancy_resolution = config.occupancy.resolution
    if occupancy_resolution == "auto":
        o = config.occupancy
        if box is None or ndc_aabb is not None:
            # forward-facing (NDC): the scene fills about half of its NDC box at any resolution (fern: 48 %
            # of the cells at 32^3 and at 96^3, 42.5 vs 43.4 samples per ray), and every update evaluates
            # the occupied cells again, so finer cells only cost (0.7 dB less after 8 minutes at 96^3)
            occupancy_resolution = o.auto_min_resolution
        else:
            # bounded: one cell spans cell_px pixel footprints; finer cells skip more of the empty space
            # around the surfaces, but every update evaluates a quarter of the cells (lego 200 px: 64^3
            # took 15.6 samples per ray where 32^3 took 20.7, and 128^3 lost more to its updates)
            extent = float((box[1] - box[0]).max())
            occupancy_resolution = math.ceil(extent / (o.cell_px * footprint / coord_scale) - 1e-6)
            occupancy_resolution = min(max(occupancy_resolution, o.auto_min_resolution), o.auto_max_resolution)
    distortion = config.grid.distortion_weight if config.field.kind == "grid" else 0.0
    if distortion == "auto":
        # forward-facing (NDC): the scene fills half of its box, so the occupancy grid keeps the haze in
        # front of the surfaces; the distortion loss gathers each ray's weight (fern: 25 instead of 42 samples
        # per ray, 1.5x the iterations in 30 minutes; +0.1 dB at 10 minutes, -0.15 dB at 30: speed, not a
        # higher end point). In a box the occupancy grid and the sparsity term hold the samples at the
        # surfaces already (lego: 5 % of the cells occupied)
        distortion = 0.01 if ndc_aabb is not None else 0.0
    sparsity = config.grid.sparsity_weight if config.field.kind == "grid" else 0.0
    if sparsity == "auto":
        # in a box the term empties the space no ray sees through (the 64 px chair overfits without it); in NDC
        # the distortion loss gathers the weight already, and the term's 4096 points a step over the whole
        # frustum cost more than they gave (fern, 10 minutes side by side: 23.54 dB with 2044 steps without
        # it, 23.29 with 1671 with it)
        sparsity = 1e-3 if ndc_aabb is None else 0.0
    num_samples, num_importance = config.num_samples, config.num_importance
    if config.occupancy.enabled and box is None and num_importance == 0:
        # no box to hold a grid (NDC, forward-facing): put the samples where the coarse pass found
        # density instead -- hierarchical sampling with the same budget of evaluations
        num_samples, num_importance = max(8, num_samples * 2 // 3), num_samples * 4 // 3
    return FitSettings(
        pos_bands=int(pos_bands), view_dependent=bool(view_dep), coord_scale=coord_scale, pixel_footprint=footprint,
        step_size=step, num_samples=num_samples, num_importance=num_importance,
        occupancy_resolution=int(occupancy_resolution), distortion_weight=float(distortion),
        sparsity_weight=float(sparsity),
        **({"grid_resolution": grid_resolution,
            "grid_features": grid_features_per_level(config, ndc_aabb is not None),
            "grid_encoding": grid_encoding_kind(config, ndc_aabb is not None)} if grid_resolution else {}),
        scene_box=None if hull_box is None else hull_box.tolist(), ndc_aabb=ndc_aabb)


def check_step_memory(config: FitConfig, derived: FitSettings, data: SceneData) -> None:
    """Refuse a fit whose first training step cannot fit in memory (:func:`anerf.limits.check_memory`):
    ``rays_per_batch`` rays of ``S`` samples each, every sample holding at least one hidden layer of
    floats for the backward pass. Marching (occupancy grid or feature grid): ``S`` is the mean in-box
    length of the training rays (8 x 8 per view) over the marching step, every cell occupied at the
    start (a box prior); a focal length of 1e12 px or a box of +-1e6 makes it astronomically large."""
    from anerf.geometry import intersect_aabb, rays_from_cameras
    from anerf.limits import check_memory

    cams = data.train
    marching = config.occupancy.enabled or config.field.kind == "grid"
    if marching and data.aabb is not None and config.occupancy.prior == "box":
        u = torch.linspace(0, cams.width - 1, 8, dtype=cams.c2w.dtype)
        v = torch.linspace(0, cams.height - 1, 8, dtype=cams.c2w.dtype)
        uv = torch.stack(torch.meshgrid(u, v, indexing="xy"), -1).reshape(1, -1, 2).expand(len(cams), -1, -1)
        rays = rays_from_cameras(cams, uv).flatten()
        near, far, _ = intersect_aabb(rays.origins, rays.directions, data.aabb[0], data.aabb[1], min_near=0.05)
        per_ray = float((far - near).clamp(min=0).double().mean()) / derived.step_size
        how = f"a marching step of {derived.step_size:.3g} (FitConfig.occupancy.step_ratio / grid.step_cells)"
    else:
        per_ray = float(derived.num_samples + derived.num_importance)
        how = "FitConfig.num_samples / num_importance"
    width = config.grid.hidden_width if config.field.kind == "grid" else config.field.width
    need = config.rays_per_batch * (per_ray * width * 4 + 32)
    check_memory(f"a training step ({config.rays_per_batch} rays x {per_ray:.3g} samples per ray x {width} features)",
                 need, f"--rays (FitConfig.rays_per_batch), {how}, or the dataset's focal length / aabb "
                       f"that set the pixel footprint ({data.source})")


def _evaluate(model, data, background, chunk, pictures: list | None = None,
              renders: dict | None = None, supersample: int = 1) -> dict[str, float]:
    """Test PSNR / SSIM over the test views (``data.test``: at most ``eval_views``), each rendered once,
    in chunks; with ``pictures``, appends a grid of (at most 4) test renders above their targets
    ``(H, W, 3)`` in [0, 1] (for TensorBoard); ``renders`` receives ``rgb`` / ``depth`` (the final
    renders reuse them instead of rendering the views again)."""
    from anerf.eval.metrics import psnr, ssim

    t0 = time.perf_counter()
    rgb, depth, spr = render_views(model, data.test, data, background, chunk, supersample)
    if renders is not None:
        renders.update(rgb=rgb, depth=depth)
    target = background.for_evaluation().composite_targets(data.test_rgb)[..., :3]
    p = psnr(rgb, target).mean().item()
    s = ssim(rgb, target).mean().item() if min(rgb.shape[1:3]) >= 11 else float("nan")
    if pictures is not None:
        from anerf.viz.image_grid import image_grid

        k = min(4, len(rgb))
        pictures.append(image_grid(torch.cat([rgb[:k], target[:k].cpu()]).numpy(), cols=k))
    return {"test_psnr": p, "test_ssim": s, "test_samples_per_ray": spr, "eval_seconds": time.perf_counter() - t0}


def training_ray_region(config: FitConfig, model, data: SceneData) -> tuple[torch.Tensor | None, float]:
    """``ray_region = "prior"``: the flat indices of the training rays (as ``data.rays(data.train)``) that
    may meet a cell the occupancy prior allows, and their share of all; ``(None, 1.0)`` for "all", or when
    there is no prior to narrow them (no occupancy grid, or a prior that allows every cell)."""
    occ = model.occupancy
    if config.ray_region != "prior" or occ is None or data.unbounded or bool(occ.prior.all()):
        return None, 1.0
    from anerf.geometry.visual_hull import pixels_seeing_cells

    seen = pixels_seeing_cells(data.train, occ.prior.cpu(), torch.stack([occ.aabb_min, occ.aabb_max]).cpu())
    region = seen.reshape(-1).nonzero().squeeze(-1)
    if len(region) == 0:
        raise ValueError(f"{data.source}: no training ray meets the occupancy prior (ray_region = 'prior')")
    return region, len(region) / seen.numel()


def _save_progress_render(out: Path, step: int, rgb: torch.Tensor) -> None:
    """The first test view ``(H, W, 3)`` in [0, 1] as rendered at ``step``: ``out/progress/step_NNNNNNN.png``."""
    image = (rgb.clamp(0, 1).cpu().numpy() * 255 + 0.5).astype(np.uint8)
    atomic_save_image(out / "progress" / f"step_{step:07d}.png", image)


class _FitRun:
    """One fit's state between its steps: data, model, optimiser, the training rays, the random generator;
    where the run stands (step, training time) is its :class:`TrainingLoop`'s (``loop``, set by :func:`fit`).

    ``mine``: this rank's slice of the global ray batch."""

    def __init__(self, config: FitConfig, data_path, folder: RunFolder, info, device, mine: slice) -> None:
        from anerf.train import distributed as dd

        self.config, self.folder, self.info, self.device, self.mine = config, folder, info, device, mine
        torch.manual_seed(config.seed)
        self.gen = torch.Generator().manual_seed(config.seed)
        data, self.background = load_scene_data(data_path, config.downscale, config.background,
                                                max_test_views=config.eval_views, train_views=config.train_views,
                                                alpha_background=config.alpha_background)
        fingerprint = data.fingerprint()
        folder.check_data(fingerprint)
        self.derived = derive_settings(config, data)
        self.data = data = scene_of_run(data, self.derived)
        check_step_memory(config, self.derived, data)
        folder.start({"config": config.to_dict(), "derived": self.derived.to_dict(), "data": str(Path(data_path).resolve()),
                      "background": str(self.background)}, fingerprint)
        self.model = model = NeRFModel.from_settings(config, self.derived, data).to(device)
        dd.broadcast_module(model, info)
        if config.compile:
            compile_fields(model)
        # grids: fused Adam, one kernel over the (large) feature tables instead of several passes
        self.optim = torch.optim.Adam(model.param_groups(config), lr=config.lr, eps=config.adam_eps,
                                      betas=tuple(config.adam_betas), fused=True if model.kind == "grid" else None)
        # all training rays, once
        self.rays = tuple(t.to(device) for t in data.rays(data.train))
        channels = data.train_rgb.shape[-1] if self.background.is_random and data.has_alpha else 3
        self.targets = self.background.composite_targets(data.train_rgb).reshape(-1, channels).to(device)
        self.adversary = None
        if config.adversarial_weight > 0 and info.enabled:
            raise ValueError("--adversarial-weight is single-process for now (its discriminator is not synchronised)")
        if config.adversarial_weight > 0:
            from anerf.train.patch_adversary import PatchAdversary

            real = self.background.for_evaluation().composite_targets(data.train_rgb)[..., :3]
            self.adversary = PatchAdversary(config.adversarial_weight, real, data.train, data.rays,
                                            patch_size=config.adversarial_patch, batch=config.adversarial_batch,
                                            device=device)
        self.best = -math.inf
        self.clock = 0.0  # rank 0's training time, for lr_decay "budget"
        self.loop: TrainingLoop | None = None

    def restore(self, state: dict[str, Any] | None) -> tuple[int, float]:
        """Continue from a checkpoint, or start the occupancy grid from the visual hull (a new run);
        returns the step and training time to go on from."""
        model, config, data = self.model, self.config, self.data
        step, elapsed = 0, 0.0
        if state is not None:
            model.load_state_dict(state["model"])
            self.optim.load_state_dict(state["optim"])
            if self.adversary is not None:
                self.adversary.load_state_dict(state["adversary"])
            self.gen.set_state(state["generator"])
            torch.set_rng_state(state["torch_rng"])
            step, elapsed, self.best = state["step"], state["elapsed"], state["best_psnr"]
        elif model.occupancy is not None and config.occupancy.prior == "hull" and (masks := data.train_masks) is not None:
            # empty space that no silhouette explains stays empty from the first step on (a resumed run's
            # checkpoint holds the prior; every rank carves the same hull, so nothing is broadcast)
            from anerf.geometry.visual_hull import visual_hull

            occ = model.occupancy
            occ.restrict(visual_hull(data.train, masks, torch.stack([occ.aabb_min, occ.aabb_max]).cpu(), occ.resolution))
        # the training rays that can see something (ray_region "prior"); region_share of all of them
        self.region, self.region_share = training_ray_region(config, model, data)
        return step, elapsed

    def lr_at(self, s: int, base: float | None = None) -> float:
        config = self.config
        exponent = s / config.lr_decay_steps
        if config.lr_decay == "budget":
            # a longer run stretches the decay over its length (rank 0's clock: the same lr on every rank)
            done = [s / config.iters] if config.iters is not None else []
            done += [self.clock / (config.minutes * 60.0)] if config.minutes is not None else []
            exponent = min(exponent, 1.0, max(done))
        return (config.lr if base is None else base) * config.lr_decay_rate ** exponent

    def checkpoint(self, is_best: bool) -> None:
        self.folder.save({"model": self.model.state_dict(), "optim": self.optim.state_dict(),
                          "generator": self.gen.get_state(), "torch_rng": torch.get_rng_state(),
                          "step": self.loop.step, "elapsed": self.loop.elapsed, "best_psnr": self.best,
                          "config": self.config.to_dict(), "derived": self.derived.to_dict(),
                          "adversary": None if self.adversary is None else self.adversary.state_dict()}, best=is_best)

    def _batch(self):
        """This rank's slice of the global batch of training rays, drawn on the CPU generator:
        ``(indices, target, (origins, directions, near, far), background)``."""
        config, gen, mine, device = self.config, self.gen, self.mine, self.device
        o, d, n, f = self.rays
        region = self.region
        idx = torch.randint(0, o.shape[0] if region is None else len(region), (config.rays_per_batch,), generator=gen)
        if region is not None:
            idx = region[idx]
        if config.pixel_jitter:  # through a random point of each pixel (drawn for the whole batch)
            offset = torch.rand(config.rays_per_batch, 2, generator=gen)[mine] - 0.5
        idx = idx[mine].to(device)
        target = self.targets[idx]
        if config.pixel_jitter:
            rays = tuple(t.to(device=device, dtype=o.dtype) for t in self.data.train_rays_at(idx.cpu(), offset))
        else:
            rays = o[idx], d[idx], n[idx], f[idx]
        bg = self.background.ray_colors(config.rays_per_batch, gen)  # drawn for the global batch
        if self.background.is_random:
            bg = bg[mine].to(device)
            target = Background.composite_per_ray(target, bg)
        elif bg is not None:
            bg = bg.to(device)
        return idx, target, rays, bg

    def train_step(self, step: int) -> tuple[dict[str, Any], torch.Tensor, int]:
        """One optimisation step; returns the render, the photometric loss and the number of rays."""
        from anerf.train import distributed as dd

        config, model, gen, device, optim = self.config, self.model, self.gen, self.device, self.optim
        idx, target, rays, bg = self._batch()
        if model.occupancy is not None:
            scale = self.derived.step_size
            fld = model.field
            model.occupancy.update(lambda x: fld.density(x) * scale, step, generator=gen,
                                   update_every=config.occupancy.update_every)
        if config.lr_decay == "budget":
            self.clock = self.folder.from_rank0(self.loop.elapsed)
        for g in optim.param_groups:
            g["lr"] = self.lr_at(step, g.get("base_lr"))
        if model.kind == "grid" and config.grid.c2f_steps > 0:
            model.field.set_progress(min(1.0, step / config.grid.c2f_steps))
        res = model.render(*rays, bg, generator=gen, training=True)
        loss = torch.mean((res["rgb"] - target[:, :3]) ** 2)
        if "rgb_coarse" in res:
            loss = loss + torch.mean((res["rgb_coarse"] - target[:, :3]) ** 2)
        if self.region is not None:  # the mean over all pixels: the others' error is exactly zero
            loss = loss * self.region_share
        photometric = loss
        reg = model.regularization(config, gen)
        if reg is not None:
            loss = loss + reg
        if self.derived.distortion_weight > 0:  # each ray's weight gathered into one stretch
            loss = loss + self.derived.distortion_weight * distortion_loss_packed(
                res["weights"], res["t"], res["deltas"], res["ray_indices"], len(idx))
        adversary = self.adversary
        if adversary is not None:  # rendered patches should look like real ones to a patch discriminator
            patch = adversary.sample(gen)
            bg_patch = None if not self.background.composites else self.background.for_evaluation().color.to(device)
            patch_rgb = model.render(patch["origins"], patch["directions"], patch["near"], patch["far"], bg_patch,
                                     generator=gen, training=True)["rgb"]
            loss = loss + adversary.generator_loss(patch_rgb)
        optim.zero_grad(set_to_none=True)
        if loss.requires_grad:  # a batch with no sample in the box (a tiny aabb) has nothing to learn from
            loss.backward()
        model.densify_sparse_gradients()
        dd.average_gradients(model, self.info)
        check_step_finite(loss, model.parameters(), self.info, step=step, what="loss", settings="lr")
        optim.step()
        if adversary is not None:
            adversary.discriminator_step(patch["real"], patch_rgb)
        return res, photometric, len(idx)


class _Rates:
    """What a log record averages over the steps since the last one."""

    def __init__(self) -> None:
        self.rays, self.seconds, self.samples, self.loss, self.steps = 0, 0.0, 0.0, 0.0, 0

    def add(self, rays: int, seconds: float, samples: float, loss: float) -> None:
        self.rays += rays
        self.seconds += seconds
        self.samples += samples
        self.loss += loss
        self.steps += 1

    def record(self) -> dict[str, float]:
        loss = self.loss / max(self.steps, 1)
        return {"train_loss": loss, "train_psnr": float(-10 * math.log10(max(loss, 1e-12))),
                "rays_per_s": self.rays / max(self.seconds, 1e-9), "samples_per_ray": self.samples / max(self.rays, 1)}


def fit(data_path: str | Path, out: str | Path, config: FitConfig, progress: bool = True,
        on_log: Callable[[dict], None] | None = None, dist_info=None,
        device: str | torch.device = "cpu", tensorboard: bool | None = None) -> dict[str, Any]:
    """Fit a radiance field to a dataset; resumes from ``out/checkpoints/latest.pt`` when present.

    ``tensorboard``: event files in ``out`` (scalars of every logged step, test renders above their
    targets at every evaluation); ``None``: when the ``tensorboard`` package is installed.

    Under ``torchrun`` (or with ``dist_info``) every rank draws the same global ray batch and
    fits its slice; gradients are averaged, only rank 0 logs, evaluates and checkpoints (see
    :mod:`anerf.train.distributed`). ``device="cuda"`` trains on ``cuda:LOCAL_RANK`` (NCCL under
    torchrun); the ray batches are drawn by a CPU generator, so a seed gives the same batches on
    any device and the checkpoint holds one generator state.

    Returns the last logged metrics plus the derived settings.
    """
    from anerf.train import distributed as dd

    info = dist_info if dist_info is not None else dd.init_distributed(device)
    main = info.is_main
    mine = dd.rank_slice(config.rays_per_batch, info)  # the global batch must split evenly
    out = Path(out)
    config.validate()
    folder = RunFolder(out, "fit", config_from_dict, info, tensorboard=tensorboard)
    folder.check(config, data_path)  # before any work; a refusal leaves the folder untouched
    run = _FitRun(config, data_path, folder, info, info.device, mine)
    step, elapsed = run.restore(folder.resume())  # metrics.jsonl cut back to the checkpoint's step
    run.loop = loop = TrainingLoop(folder, config, step=step, elapsed=elapsed, desc="fit",
                                   show_progress=progress and main)
    last: dict[str, Any] = {}
    last_renders: dict[str, Any] = {}  # the test renders of the latest evaluation
    rates = _Rates()
    pending_evals = sorted(s for s in config.eval_at_seconds if s > loop.elapsed)
    for step in loop:
        res, photometric, rays = run.train_step(step)
        dt = loop.step_done()
        rates.add(rays, dt, float(res["samples_evaluated"]), float(photometric.detach()))
        ends = loop.iters_done or loop.elapsed >= loop.budget
        log_now = loop.due(config.log_every) or ends or loop.stop_requested
        crossed = [s for s in pending_evals if loop.elapsed >= s]
        pending_evals = [s for s in pending_evals if loop.elapsed < s]
        # an interrupted run checkpoints at once (a scheduler's grace period is short); no evaluation
        eval_now = (loop.due(config.eval_every) or ends or bool(crossed)) and not loop.stop_requested
        if log_now or eval_now:
            rec = {"step": loop.step, "seconds": round(loop.elapsed, 3), **rates.record(), "lr": run.lr_at(loop.step)}
            if run.model.occupancy is not None:
                rec["occupied_fraction"] = run.model.occupancy.fraction_occupied()
            rec["world_size"] = info.world_size
            if run.region is not None:
                rec["ray_region_share"] = run.region_share
            pictures: list = []
            if eval_now and main:
                last_renders = {"step": loop.step}
                rec.update(_evaluate(run.model, run.data, run.background, config.render_chunk, pictures, last_renders,
                                     config.eval_supersample))
                if config.progress_renders:  # a picture of the run's progress (Figure 4 of the seed)
                    _save_progress_render(out, loop.step, last_renders["rgb"][0])
            folder.log(rec)
            for picture in pictures:
                folder.log_image("test_renders", picture, loop.step)
            loop.bar.set_postfix(psnr=f"{rec.get('test_psnr', rec['train_psnr']):.2f}",
                                 rays_s=f"{rec['rays_per_s']:.0f}")
            last = rec
            if on_log:
                on_log(rec)
            rates = _Rates()
            if eval_now and main:
                is_best = rec["test_psnr"] > run.best
                run.best = max(run.best, rec["test_psnr"])
                run.checkpoint(is_best)
        if loop.due(config.checkpoint_every) and not (eval_now and main):  # its own cadence, logged or not
            run.checkpoint(False)
    loop.close()
    if loop.stop_requested or loop.step == 0 or not last:
        run.checkpoint(False)
    folder.close()
    if config.final_renders and main and not loop.stop_requested:
        # the evaluation of the last step rendered the test views already
        _write_renders(run.model, run.data, run.background, config, out,
                       test_renders=last_renders if last_renders.get("step") == loop.step else None)
    folder.release()
    if dist_info is None:  # the group this call joined: every rank leaves it together
        dd.shutdown_distributed(info)
    return {**last, "step": loop.step, "derived": run.derived.to_dict(), "best_test_psnr": run.best,
            "interrupted": loop.stop_requested, "signal": loop.signal_name}


def _write_renders(model, data, background, config, out: Path, max_views: int = 4,
                   test_renders: dict | None = None) -> None:
    """Test-view renders (RGB + depth) and an orbit GIF under ``out/renders`` and ``out/samples``;
    ``test_renders`` (``rgb``, ``depth`` of the test views at this step) are written as they are."""
    import imageio.v3 as iio

    from anerf.geometry import Intrinsics, orbit_poses, pose_angles

    cams = data.test[torch.arange(min(max_views, len(data.test)))]
    if test_renders is not None:
        rgb, depth = test_renders["rgb"][:len(cams)], test_renders["depth"][:len(cams)]
    else:
        rgb, depth, _ = render_views(model, cams, data, background, config.render_chunk, config.eval_supersample)
    for k in range(len(cams)):
        atomic_save_image(out / "renders" / f"test_{k:03d}.png", (rgb[k].numpy() * 255 + 0.5).astype(np.uint8))
        d = depth[k].numpy()
        dn = (d - d.min()) / max(float(np.ptp(d)), 1e-9)
        atomic_save_image(out / "renders" / f"test_{k:03d}_depth.png", (dn * 255 + 0.5).astype(np.uint8))
    if data.kind == "llff":
        from anerf.geometry import llff_spiral_path

        path = llff_spiral_path(data.train.c2w.double(), torch.tensor([[1.0, 10.0]], dtype=torch.float64), n_frames=24)
    else:
        _, elev, radius = pose_angles(data.train.c2w.double(), target=tuple(data.scene_center.tolist()))
        path = orbit_poses(24, radius=float(radius.median()), elevation=float(elev.median()),
                           target=tuple(data.scene_center.tolist()), dtype=torch.float64)
    intr: Intrinsics = data.train.intrinsics[0]
    scale = min(1.0, 128 / max(intr.width, intr.height))  # a preview: at most 128 px on the long side
    if scale < 1.0:
        intr = intr.scale(scale)  # NDC rays still use the full-resolution reference camera (same mapping)
    frames, _, _ = render_views(model, Cameras(intr, path.float()), data, background, config.render_chunk)
    gif = (frames.numpy() * 255 + 0.5).astype(np.uint8)
    (out / "samples").mkdir(parents=True, exist_ok=True)
    iio.imwrite(out / "samples" / "orbit.gif", list(gif), extension=".gif", duration=80, loop=0)
