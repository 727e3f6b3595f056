"""Supervised NeRF fitting: ``anerf fit DATA --preset fast|vanilla --out RUN``.

Reads Blender / nerfstudio data (NeRF-Synthetic or ours) or LLFF data (NDC rays for
forward-facing scenes), fits a radiance field by photometric MSE on random rays, evaluates
test PSNR / SSIM, and writes ``RUN/config.json``, ``RUN/metrics.jsonl``, ``RUN/checkpoints/``
(atomic ``latest.pt`` / ``best.pt``; a rerun resumes), ``RUN/renders/`` and ``RUN/samples/``.

What the data decides ("auto" in :class:`~anerf.config.FitConfig`):

* bounds: the scene box of the transforms file (``aabb``) or +-1.5 (NeRF-Synthetic, as
  nerfstudio); per-ray near / far from the box; rays that miss it get background only;
  LLFF: NDC, ``[0, 1]``;
* background: white when the images have an alpha channel (composited into the targets),
  else none;
* PE bands: the highest band whose period spans two pixel footprints at the nearest object
  distance (:func:`anerf.models.encoding.auto_num_bands`);
* view dependence: off when the dataset has depth maps and the colours of the same surface
  point agree across views (median difference < 1/100), on otherwise;
* marching step (occupancy mode): ``step_ratio`` x the pixel footprint;
* sampling without a scene box (NDC): the occupancy preset switches to hierarchical sampling
  (2/3 of the stratified budget coarse, 4/3 fine);
* grid field (``field.kind = "grid"``, the ``grid`` preset): the finest grid resolution makes
  one cell ``grid.finest_cell_px`` pixel footprints across, and the marching step is
  ``grid.step_cells`` finest cells; samples are packed (:mod:`anerf.models.packed`).
"""

from __future__ import annotations

import contextlib
import json
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from anerf.config import FitConfig, config_from_dict
from anerf.geometry import Cameras, RayBundle, intersect_aabb, ndc_rays, rays_from_cameras
from anerf.io import atomic_save_image
from anerf.progress import progress_bar
from anerf.models.pipeline import RenderSettings, render_rays, render_rays_chunked
from anerf.train.run_folder import RunFolder, progress_total, stop_on_signals

__all__ = ["SceneData", "load_scene_data", "NeRFModel", "fit", "render_views"]


@dataclass
class SceneData:
    """Training and test views with everything the data decided."""

    kind: str  # "blender" or "llff"
    train: Cameras
    test: Cameras
    train_rgb: torch.Tensor  # (N, H, W, 3) targets (composited over the background when images have alpha)
    test_rgb: torch.Tensor
    aabb: torch.Tensor | None  # (2, 3) scene box, None for NDC
    has_alpha: bool
    depth_dir: Path | None  # dataset folder holding depth maps (ours), for the view-dependence test
    scene_center: torch.Tensor
    scene_radius: float
    source: Path
    ndc_intrinsics: Any = None


def _first_existing(path: Path, names) -> Path | None:
    for n in names:
        if (path / n).is_file():
            return path / n
    return None


def load_scene_data(path: str | Path, downscale: float = 1.0, background: str = "auto",
                    max_test_views: int | None = None) -> tuple[SceneData, str]:
    """Load a Blender / nerfstudio or LLFF dataset; returns the data and the resolved background."""
    from anerf.data.parsers import parse_blender, parse_llff

    path = Path(path)
    if path.is_dir() and (path / "poses_bounds.npy").is_file():
        scene = parse_llff(path)
        if downscale != 1.0:
            warnings.warn("downscale is ignored for LLFF data; pick the images_N folder instead", stacklevel=2)
        train_idx, test_idx = scene.metadata["i_train"], scene.metadata["i_test"]
        train, test = scene.subset(train_idx), scene.subset(test_idx)
        rgb_tr = train.load_images()[..., :3]
        rgb_te = test.load_images()[..., :3]
        centers = scene.cameras.centers
        data = SceneData("llff", train.cameras, test.cameras, rgb_tr, rgb_te, None, False, None,
                         centers.mean(0), float(scene.near.min()) if scene.near is not None else 1.0, path,
                         ndc_intrinsics=scene.cameras.intrinsics[0])
        return data, ("none" if background == "auto" else background)

    train_file = path if path.is_file() else _first_existing(path, ["transforms_train.json", "transforms.json"])
    if train_file is None:
        raise FileNotFoundError(f"{path}: no transforms_train.json / transforms.json / poses_bounds.npy")
    folder = train_file.parent
    test_file = _first_existing(folder, ["transforms_test.json", "transforms_val.json"])
    kw = {"skip_missing_images": True, "downscale": downscale}
    train = parse_blender(train_file, **kw)
    if len(train) == 0:
        _no_images(train_file)
    test = parse_blender(test_file, **kw) if test_file is not None and test_file != train_file else train
    if len(test) == 0:
        test = train
    if max_test_views is not None and len(test) > max_test_views:
        test = test.subset(list(range(max_test_views)))
    img_tr = train.load_images()
    img_te = test.load_images()
    has_alpha = img_tr.shape[-1] == 4
    if background == "auto":
        background = "white" if has_alpha else "none"
    meta = json.loads(train_file.read_text())
    box = torch.tensor(meta["aabb"], dtype=torch.float32) if "aabb" in meta else torch.tensor(
        [[-1.5] * 3, [1.5] * 3])
    center = box.mean(0)
    radius = float((box[1] - box[0]).norm() / 2)
    depth_dir = folder if train.metadata.get("has_depth") or any("depth_file_path" in f for f in meta.get("frames", [])) \
        else None
    data = SceneData("blender", train.cameras, test.cameras, img_tr, img_te, box, has_alpha, depth_dir, center,
                     radius, path)
    return data, background


def _no_images(train_file: Path) -> None:
    """Raise the error of a transforms file none of whose frames has its image on disk."""
    from anerf.data.parsers import DatasetError

    frames = json.loads(train_file.read_text()).get("frames") or []
    if not frames:
        raise DatasetError(train_file, "lists no frames")
    first = (train_file.parent / str(frames[0].get("file_path", "?"))).as_posix()
    raise DatasetError(train_file, f"none of its {len(frames)} frames has its image file (the first: {first}); "
                                   "nothing to fit")


def _targets(images: torch.Tensor, background: str) -> torch.Tensor:
    """RGB targets ``(N, H, W, 3)``; RGBA composited over a fixed background (random: later, per ray)."""
    if images.shape[-1] == 3:
        return images
    rgb, a = images[..., :3], images[..., 3:]
    if background == "white":
        return rgb * a + (1 - a)
    if background == "black":
        return rgb * a
    return torch.cat([rgb * a, a], -1)  # premultiplied + alpha: "random" composites per ray


class NeRFModel(torch.nn.Module):
    """Field(s), occupancy grid and the per-scene ray settings of a supervised fit."""

    def __init__(self, config: FitConfig, pos_bands: int, view_dependent: bool, coord_scale: float,
                 aabb: torch.Tensor | None, step_size: float, unbounded: bool,
                 num_samples: int | None = None, num_importance: int | None = None,
                 grid_resolution: int | None = None):
        super().__init__()
        from anerf.models.field import RadianceField

        f = config.field
        self.kind = f.kind
        if f.kind not in ("mlp", "grid"):
            raise ValueError(f"config field.kind must be 'mlp' or 'grid', got {f.kind!r}")
        if f.kind == "grid" and (aabb is None or not config.occupancy.enabled):
            raise ValueError("field.kind 'grid' needs a scene box (Blender-style data, not LLFF / NDC) and "
                             "occupancy.enabled")

        def make_field():
            if f.kind == "grid":
                from anerf.models.grid_field import GridField

                g = config.grid
                return GridField(aabb[0].tolist(), aabb[1].tolist(), num_levels=g.num_levels,
                                 features_per_level=g.features_per_level, log2_table_size=g.log2_table_size,
                                 base_resolution=min(g.base_resolution, grid_resolution),
                                 finest_resolution=grid_resolution, hidden_width=g.hidden_width,
                                 geo_feat_dim=g.geo_feat_dim, color_width=g.color_width, dir_bands=f.dir_bands,
                                 view_dependent=view_dependent, density_activation=f.density_activation,
                                 decoder_precision=config.precision,
                                 start_levels=min(g.c2f_start_levels, g.num_levels) if g.c2f_steps > 0 else None)
            return RadianceField(pos_bands=pos_bands, dir_bands=f.dir_bands, width=f.width, depth=f.depth,
                                 skips=tuple(f.skips), color_width=f.color_width, view_dependent=view_dependent,
                                 density_activation=f.density_activation, coord_scale=coord_scale)

        self.field = make_field()
        num_samples = config.num_samples if num_samples is None else num_samples
        num_importance = config.num_importance if num_importance is None else num_importance
        self.fine_field = make_field() if (config.separate_fine_field and num_importance > 0) else None
        self.occupancy = None
        if config.occupancy.enabled and aabb is not None:
            from anerf.models.occupancy import OccupancyGrid

            o = config.occupancy
            self.occupancy = OccupancyGrid(aabb[0].tolist(), aabb[1].tolist(), resolution=o.resolution,
                                           ema_decay=o.ema_decay, threshold=o.threshold, warmup_steps=o.warmup_steps)
        self.settings = RenderSettings(num_samples=num_samples, num_importance=num_importance,
                                       perturb=config.perturb, occupancy=self.occupancy is not None, step_size=step_size, unbounded=unbounded,
                                       packed=f.kind == "grid")
        # the grid field casts its decoder itself (grid lookups and compositing stay fp32)
        self.precision = config.precision if f.kind == "mlp" else "fp32"

    @classmethod
    def from_derived(cls, config: FitConfig, derived: dict[str, Any], data: "SceneData") -> "NeRFModel":
        """The model of a run from its config and the values derived from the data (``config.json``)."""
        return cls(config, derived["pos_bands"], derived["view_dependent"], derived["coord_scale"], data.aabb,
                   derived["step_size"], unbounded=data.kind == "llff", num_samples=derived.get("num_samples"),
                   num_importance=derived.get("num_importance"), grid_resolution=derived.get("grid_resolution"))

    def param_groups(self, config: FitConfig) -> list[dict[str, Any]]:
        """Adam parameter groups: one group for an MLP run (at ``config.lr``); for a grid run the
        tables (``grid.grid_lr``, no weight decay) and the decoder (``config.lr``), each with its
        ``base_lr`` that the schedule scales."""
        if self.kind == "grid":
            g = config.grid
            return [{"params": self.field.grid_parameters(), "lr": g.grid_lr, "base_lr": g.grid_lr, "weight_decay": 0.0},
                    {"params": self.field.decoder_parameters(), "lr": config.lr, "base_lr": config.lr,
                     "weight_decay": g.decoder_weight_decay}]
        params = list(self.field.parameters()) + (list(self.fine_field.parameters()) if self.fine_field else [])
        return [{"params": params, "lr": config.lr}]  # no base_lr key: MLP checkpoints stay as they were

    def regularization(self, config: FitConfig, generator: torch.Generator) -> torch.Tensor | None:
        """Grid regularisers (total variation, sparsity) for the loss, or ``None`` when all are off."""
        if self.kind != "grid":
            return None
        g = config.grid
        terms = []
        if g.tv_weight > 0:
            terms.append(g.tv_weight * self.field.encoding.total_variation(g.tv_vertices, generator=generator))
        if g.sparsity_weight > 0:
            lo, hi = self.field.encoding.aabb_min, self.field.encoding.aabb_max
            pts = lo + (hi - lo) * torch.rand(g.sparsity_points, 3, generator=generator).to(lo.device)
            # opacity of one marching step: pushes empty space to exactly empty, saturates on surfaces
            terms.append(g.sparsity_weight * (-torch.expm1(-self.field.density(pts) * self.settings.step_size)).mean())
        return sum(terms) if terms else None

    def render(self, origins, directions, near, far, background, generator=None, training=True, chunk=None):
        """Render rays ``(R, 3)`` / ``(R,)`` bounds, moved to the model's device (no-op when there)."""
        dev = next(self.parameters()).device
        origins, directions, near, far = (t.to(dev) for t in (origins, directions, near, far))
        if background is not None:
            background = background.to(dev)
        settings = self.settings if training else RenderSettings(**{**self.settings.__dict__, "perturb": False})
        ctx = (torch.autocast(dev.type, dtype=torch.bfloat16) if self.precision == "bf16"
               else contextlib.nullcontext())
        with ctx:
            kw = dict(fine_field=self.fine_field, occupancy=self.occupancy, background=background,
                      generator=generator, training=training)
            if chunk is None:
                return render_rays(self.field, origins, directions, near, far, settings, **kw)
            return render_rays_chunked(self.field, origins, directions, near, far, settings, chunk=chunk, **kw)


def compile_fields(model: NeRFModel) -> None:
    """``torch.compile`` the model's fields in place (``nn.Module.compile``: parameters and
    ``state_dict`` keys unchanged, so checkpoints load with or without it). Sample counts vary per
    batch under occupancy marching, hence dynamic shapes."""
    for f in (model.field, model.fine_field):
        if f is not None:
            f.compile(dynamic=True)


def _rays_with_bounds(cams: Cameras, data: SceneData) -> tuple[torch.Tensor, ...]:
    """``origins, directions, near, far`` ``(N * H * W, ...)`` for all pixels of ``cams``."""
    rays = rays_from_cameras(cams).flatten()
    if data.kind == "llff":
        rb = RayBundle(rays.origins, rays.directions, rays.z_scale)
        nd = ndc_rays(rb, data.ndc_intrinsics, near=1.0)
        return nd.origins, nd.directions, nd.near, nd.far
    near, far, hit = intersect_aabb(rays.origins, rays.directions, data.aabb[0], data.aabb[1], min_near=0.05)
    return rays.origins, rays.directions, near, far


def _rays_at_pixels(cams: Cameras, pixels: torch.Tensor, data: SceneData) -> tuple[torch.Tensor, ...]:
    """``origins, directions, near, far`` ``(B * P, ...)`` through ``pixels (B, P, 2)`` of ``cams``."""
    rays = rays_from_cameras(cams, pixels).flatten()
    if data.kind == "llff":
        nd = ndc_rays(RayBundle(rays.origins, rays.directions, rays.z_scale), data.ndc_intrinsics, near=1.0)
        return nd.origins, nd.directions, nd.near, nd.far
    near, far, _ = intersect_aabb(rays.origins, rays.directions, data.aabb[0], data.aabb[1], min_near=0.05)
    return rays.origins, rays.directions, near, far


def _view_dependence_from_data(data: SceneData) -> bool:
    """Off when the dataset's depth maps show the same surface point with the same colour in all views."""
    if data.depth_dir is None:
        return True
    try:
        from anerf.eval.multiview import check_dataset

        report = check_dataset(data.depth_dir, pairs=8)
    except Exception:  # noqa: BLE001 - no usable depth: keep view dependence
        return True
    diff = report.get("median_color_diff")
    return diff is None or diff >= 0.01


def _derive(config: FitConfig, data: SceneData) -> dict[str, Any]:
    """Resolve the "auto" values from the data."""
    from anerf.models.encoding import auto_num_bands, pixel_footprint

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
    grid_resolution = None
    if config.field.kind == "grid" and data.aabb is not None:
        g = config.grid
        extent = float((data.aabb[1] - data.aabb[0]).max())
        grid_resolution = g.finest_resolution
        if grid_resolution == "auto":
            cell = g.finest_cell_px * footprint / coord_scale
            grid_resolution = min(max(math.ceil(extent / cell - 1e-6), g.base_resolution), g.max_resolution)
        grid_resolution = int(grid_resolution)
        step = g.step_cells * extent / grid_resolution
    num_samples, num_importance = config.num_samples, config.num_importance
    if config.occupancy.enabled and data.aabb is None and num_importance == 0:
        # no box to hold a grid (NDC, forward-facing): put the samples where the coarse pass found
        # density instead -- hierarchical sampling with the same budget of evaluations
        num_samples, num_importance = max(8, num_samples * 2 // 3), num_samples * 4 // 3
    return {"pos_bands": int(pos_bands), "view_dependent": bool(view_dep), "coord_scale": coord_scale,
            "pixel_footprint": footprint, "step_size": step, "num_samples": num_samples,
            "num_importance": num_importance, **({"grid_resolution": grid_resolution} if grid_resolution else {})}


def _eval_background(background: str) -> str:
    """Evaluation composites over a fixed colour: white for a random training background."""
    return "white" if background == "random" else background


def render_views(model: NeRFModel, cams: Cameras, data: SceneData, background: str, chunk: int
                 ) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Render full images ``(B, H, W, 3)`` and expected z-depth ``(B, H, W)``; also samples per ray."""
    o, d, n, f = _rays_with_bounds(cams, data)
    bg = _eval_background(background)
    bg = None if bg == "none" else torch.tensor([1.0, 1.0, 1.0] if bg == "white" else [0.0, 0.0, 0.0])
    with torch.no_grad():
        out = model.render(o, d, n, f, bg, training=False, chunk=chunk)
    b, h, w = len(cams), cams.height, cams.width
    rgb = out["rgb"].reshape(b, h, w, 3).clamp(0, 1).cpu()
    depth = out["depth"].reshape(b, h, w).cpu()
    return rgb, depth, float(out["samples_evaluated"]) / o.shape[0]


def _evaluate(model, data, background, chunk, pictures: list | None = None) -> dict[str, float]:
    """Test PSNR / SSIM; with ``pictures``, appends a grid of (at most 4) test renders above their
    targets ``(H, W, 3)`` in [0, 1] (for TensorBoard)."""
    from anerf.eval.metrics import psnr, ssim

    rgb, _, spr = render_views(model, data.test, data, background, chunk)
    target = _targets(data.test_rgb, _eval_background(background))[..., :3]
    p = psnr(rgb, target).mean().item()
    s = ssim(rgb, target).mean().item() if min(rgb.shape[1:3]) >= 11 else float("nan")
    if pictures is not None:
        from anerf.viz.image_grid import image_grid

        k = min(4, len(rgb))
        pictures.append(image_grid(torch.cat([rgb[:k], target[:k].cpu()]).numpy(), cols=k))
    return {"test_psnr": p, "test_ssim": s, "test_samples_per_ray": spr}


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
    device = info.device
    main = info.is_main
    mine = dd.rank_slice(config.rays_per_batch, info)
    out = Path(out)
    folder = RunFolder(out, "fit", config_from_dict, info, tensorboard=tensorboard)
    folder.check(config, data_path)  # before any work; a refusal leaves the folder untouched

    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    data, background = load_scene_data(data_path, config.downscale, config.background,
                                       max_test_views=config.eval_views)
    fingerprint = data_fingerprint(data)
    folder.check_data(fingerprint)
    derived = _derive(config, data)
    folder.start({"config": config.to_dict(), "derived": derived, "data": str(Path(data_path).resolve()),
                  "background": background}, fingerprint)
    model = NeRFModel.from_derived(config, derived, data).to(device)
    dd.broadcast_module(model, info)
    if config.compile:
        compile_fields(model)
    groups = model.param_groups(config)
    if model.kind == "grid":
        # fused Adam: one kernel over the (large) feature tables instead of several passes
        optim = torch.optim.Adam(groups, eps=1e-15, fused=True)
    else:
        optim = torch.optim.Adam(groups, lr=config.lr, eps=1e-15 if config.preset == "fast" else 1e-8)

    # all training rays, once
    o, d, n, f = (t.to(device) for t in _rays_with_bounds(data.train, data))
    targets = _targets(data.train_rgb, background).reshape(-1, data.train_rgb.shape[-1] if background == "random"
                                                           and data.has_alpha else 3).to(device)
    adversary = None
    if config.adversarial_weight > 0 and info.enabled:
        raise ValueError("--adversarial-weight is single-process for now (its discriminator is not synchronised)")
    if config.adversarial_weight > 0:
        from anerf.train.patch_adversary import PatchAdversary

        adversary = PatchAdversary(config.adversarial_weight, _targets(data.train_rgb, _eval_background(background))[..., :3],
                                   data.train, lambda cams, px: _rays_at_pixels(cams, px, data),
                                   patch_size=config.adversarial_patch, batch=config.adversarial_batch, device=device)
    step, elapsed, best = 0, 0.0, -math.inf
    state = folder.resume()  # metrics.jsonl cut back to the checkpoint's step
    if state is not None:
        model.load_state_dict(state["model"])
        optim.load_state_dict(state["optim"])
        if adversary is not None:
            adversary.load_state_dict(state["adversary"])
        gen.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        step, elapsed, best = state["step"], state["elapsed"], state["best_psnr"]

    def lr_at(s: int, base: float | None = None) -> float:
        return (config.lr if base is None else base) * 0.1 ** (s / config.lr_decay_steps)

    def checkpoint(is_best: bool) -> None:
        folder.save({"model": model.state_dict(), "optim": optim.state_dict(),
                                              "generator": gen.get_state(), "torch_rng": torch.get_rng_state(),
                                              "step": step, "elapsed": elapsed, "best_psnr": best,
                                              "config": config.to_dict(), "derived": derived,
                    "adversary": None if adversary is None else adversary.state_dict()}, best=is_best)

    last: dict[str, Any] = {}
    budget = config.minutes * 60.0 if config.minutes is not None else math.inf
    bar = progress_bar(total=progress_total(config), initial=step, desc="fit", unit="it", disable=not (progress and main))

    def keep_going() -> bool:  # rank 0's clock and signals decide, so every rank stops at the same step
        return folder.keep_going(step < config.iters and elapsed < budget and not stop.requested)

    rays_since, time_since, samples_since = 0, 0.0, 0.0
    loss_acc, loss_n = 0.0, 0
    pending_evals = sorted(s for s in config.eval_at_seconds if s > elapsed)
    with stop_on_signals() as stop:  # SIGINT / SIGTERM: checkpoint and stop
        while keep_going():
            t0 = time.perf_counter()
            # this rank's slice of the global batch, drawn on the CPU generator
            idx = torch.randint(0, o.shape[0], (config.rays_per_batch,), generator=gen)[mine].to(device)
            target = targets[idx]
            bg = None
            if background == "white":
                bg = torch.ones(3, device=device)
            elif background == "black":
                bg = torch.zeros(3, device=device)
            elif background == "random":
                bg = torch.rand(config.rays_per_batch, 3, generator=gen)[mine].to(device)
                if target.shape[-1] == 4:  # premultiplied + alpha
                    target = target[:, :3] + (1 - target[:, 3:]) * bg
            if model.occupancy is not None:
                scale = derived["step_size"]
                fld = model.field
                model.occupancy.update(lambda x: fld.density(x) * scale, step, generator=gen,
                                       update_every=config.occupancy.update_every)
            for g in optim.param_groups:
                g["lr"] = lr_at(step, g.get("base_lr"))
            if model.kind == "grid" and config.grid.c2f_steps > 0:
                model.field.set_progress(min(1.0, step / config.grid.c2f_steps))
            res = model.render(o[idx], d[idx], n[idx], f[idx], bg, generator=gen, training=True)
            loss = torch.mean((res["rgb"] - target[:, :3]) ** 2)
            if "rgb_coarse" in res:
                loss = loss + torch.mean((res["rgb_coarse"] - target[:, :3]) ** 2)
            photometric = loss
            reg = model.regularization(config, gen)
            if reg is not None:
                loss = loss + reg
            if adversary is not None:  # rendered patches should look like real ones to a patch discriminator
                patch = adversary.sample(gen)
                bg_patch = (None if background == "none" else bg if bg is not None and bg.dim() == 1
                            else torch.ones(3, device=device))
                patch_rgb = model.render(patch["origins"], patch["directions"], patch["near"], patch["far"], bg_patch,
                                         generator=gen, training=True)["rgb"]
                loss = loss + adversary.generator_loss(patch_rgb)
            optim.zero_grad(set_to_none=True)
            loss.backward()
            dd.average_gradients(model, info)
            optim.step()
            if adversary is not None:
                adversary.discriminator_step(patch["real"], patch_rgb)
            step += 1
            dt = time.perf_counter() - t0
            elapsed += dt
            rays_since += len(idx)
            time_since += dt
            samples_since += float(res["samples_evaluated"])
            loss_acc += float(photometric.detach())
            loss_n += 1
            bar.update(1)
            log_now = step % config.log_every == 0 or step >= config.iters or elapsed >= budget or stop.requested
            crossed = [s for s in pending_evals if elapsed >= s]
            pending_evals = [s for s in pending_evals if elapsed < s]
            # an interrupted run checkpoints at once (a scheduler's grace period is short); no evaluation
            eval_now = (step % config.eval_every == 0 or step >= config.iters or elapsed >= budget
                        or bool(crossed)) and not stop.requested
            if log_now or eval_now:
                rec = {"step": step, "seconds": round(elapsed, 3), "train_loss": loss_acc / max(loss_n, 1),
                       "train_psnr": float(-10 * math.log10(max(loss_acc / max(loss_n, 1), 1e-12))),
                       "rays_per_s": rays_since / max(time_since, 1e-9),
                       "samples_per_ray": samples_since / max(rays_since, 1), "lr": lr_at(step)}
                if model.occupancy is not None:
                    rec["occupied_fraction"] = model.occupancy.fraction_occupied()
                rec["world_size"] = info.world_size
                pictures: list = []
                if eval_now and main:
                    rec.update(_evaluate(model, data, background, config.render_chunk, pictures))
                folder.log(rec)
                for picture in pictures:
                    folder.log_image("test_renders", picture, step)
                bar.set_postfix(psnr=f"{rec.get('test_psnr', rec['train_psnr']):.2f}", rays_s=f"{rec['rays_per_s']:.0f}")
                last = rec
                if on_log:
                    on_log(rec)
                rays_since, time_since, samples_since, loss_acc, loss_n = 0, 0.0, 0.0, 0.0, 0
                if eval_now and main:
                    is_best = rec["test_psnr"] > best
                    best = max(best, rec["test_psnr"])
                    checkpoint(is_best)
            elif step % config.checkpoint_every == 0:
                checkpoint(False)
    bar.close()
    if stop.requested or step == 0 or not last:
        checkpoint(False)
    folder.close()
    if config.final_renders and main and not stop.requested:
        _write_renders(model, data, background, config, out)
    return {**last, "step": step, "derived": derived, "best_test_psnr": best, "interrupted": stop.requested,
            "signal": stop.name}


def data_fingerprint(data: SceneData) -> dict[str, Any]:
    """What a resumed fit checks its data against: the kind, the view counts and the image size."""
    return {"kind": data.kind, "train_views": len(data.train), "test_views": len(data.test),
            "height": int(data.train.height), "width": int(data.train.width), "alpha": bool(data.has_alpha)}


def _write_renders(model, data, background, config, out: Path, max_views: int = 4) -> None:
    """Test-view renders (RGB + depth) and an orbit GIF under ``out/renders`` and ``out/samples``."""
    import imageio.v3 as iio

    from anerf.geometry import Intrinsics, orbit_poses, pose_angles

    cams = data.test[torch.arange(min(max_views, len(data.test)))]
    rgb, depth, _ = render_views(model, cams, data, background, config.render_chunk)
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
