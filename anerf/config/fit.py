"""The schema of ``anerf fit``: :class:`FitConfig` and its sections (field, occupancy grid, feature grid).

``"auto"`` values are derived from the data when a run starts (see :mod:`anerf.train.fit`): PE bands
from the pixel footprint, view dependence from the dataset's multiview colour consistency, background
from the images' alpha, marching step from the pixel footprint. The measurements behind the defaults
and the presets are in ``bench/results/`` (``real_scenes/README.md`` for the grids, ``presets.md``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass
from dataclasses import field as dc_field
from typing import Any

from anerf.config.checks import (DENSITY_ACTIVATIONS, check_auto_bool, check_band, check_betas, check_budget,
                                 check_choice, check_int, check_nonnegative, check_positive, check_seed,
                                 check_setting_types)

__all__ = ["FieldConfig", "OccupancyConfig", "GridConfig", "FitConfig", "FIT_SECTIONS", "fit_config_of"]


@dataclass
class FieldConfig:
    """Radiance-field MLP (see :class:`anerf.models.fields.mlp_field.RadianceField`).

    ``kind = "grid"`` builds a :class:`anerf.models.fields.grid_field.GridField` instead (options in
    :class:`GridConfig`); it reads ``dir_bands``, ``view_dependent`` and ``density_activation`` from here.
    """

    kind: str = "mlp"  # "mlp" (RadianceField) or "grid" (GridField)
    pos_bands: int | str = 10  # or "auto": highest band the images resolve
    dir_bands: int = 4
    width: int = 256
    depth: int = 8
    skips: tuple[int, ...] = (4,)
    color_width: int = 128
    view_dependent: bool | str = True  # or "auto": off when views agree in colour
    density_activation: str = "softplus"


@dataclass
class OccupancyConfig:
    """Occupancy grid for empty-space skipping (bounded scenes only)."""

    enabled: bool = False
    resolution: int | str = 64  # cells per axis, or "auto": one cell spans cell_px pixel footprints
    cell_px: float = 8.0  # "auto" resolution: cell size in pixel footprints (4 finest cells of the grid preset)
    auto_min_resolution: int = 32  # "auto" stays within [auto_min_resolution, auto_max_resolution]:
    auto_max_resolution: int = 96  # a finer grid skips more, but its updates cost more than they save
    update_every: int = 16
    warmup_steps: int = 256
    threshold: float = 0.01  # on sigma * step (opacity of one step), as nerfacc
    ema_decay: float = 0.95
    step_ratio: float = 0.5  # marching step = step_ratio * pixel footprint
    # "hull": on data with alpha, cells outside the visual hull of the training silhouettes are never
    # evaluated nor occupied (the grid starts from the hull, not from the whole box); "box": every cell
    prior: str = "box"


@dataclass
class GridConfig:
    """Multi-resolution feature-grid field (``field.kind = "grid"``, :class:`anerf.models.fields.grid_field.GridField`)."""

    # "hash": instant-NGP's multi-resolution (dense / hashed) grids of num_levels levels; "vm": TensoRF's
    # vector-matrix factors (anerf.models.fields.encodings.vector_matrix), vm_scales scales (each half the cells of
    # the next, the finest at finest_resolution) of vm_components plane-line pairs; "auto": vm in a box, hash in NDC
    encoding: str = "hash"
    num_levels: int = 8
    vm_scales: int = 2
    vm_components: int = 16
    vm_init_scale: float = 0.1  # factors start N(0, this^2) (a product of zeros has no gradient)
    # or "auto": 4 in NDC (forward-facing scenes fill half their box and stay underfit), 2 in a box (a wider
    # table row costs more in Adam and zeroing than it gives)
    features_per_level: int | str = 2
    log2_table_size: int = 20  # levels with (N + 1)^3 <= 2^this vertices are dense, finer ones hashed
    base_resolution: int = 16
    finest_resolution: int | str = "auto"  # or cells per axis; auto: finest cell = finest_cell_px pixel footprints
    finest_cell_px: float = 2.0
    max_resolution: int = 2048  # cap on the auto resolution
    hidden_width: int = 64
    geo_feat_dim: int = 15
    color_width: int = 64
    step_cells: float = 1.0  # marching step = step_cells * finest cell (replaces occupancy.step_ratio)
    # NDC (LLFF): marching step in depth = the NDC depth change that moves a point this many pixels
    # between neighbouring training views (median nearest-neighbour baseline); never below one finest cell
    ndc_parallax_px: float = 0.5
    grid_lr: float = 1e-2  # Adam lr of the feature tables (the decoder uses FitConfig.lr)
    decoder_weight_decay: float = 0.0
    tv_weight: float = 0.0  # total variation of the dense levels (random vertices), added to the loss
    tv_vertices: int = 4096
    # mean opacity of one step at random box points, added to the loss; "auto": 1e-3 in a box, 0 in NDC (the
    # distortion loss empties a forward-facing frustum)
    sparsity_weight: float | str = 0.0
    # mip-NeRF 360's distortion loss of the training rays (in t), added to the loss; "auto": 0.01 in NDC
    # (forward-facing: the occupancy grid cannot empty the frustum), 0 in a box (occupancy + sparsity do)
    distortion_weight: float | str = 0.0
    sparsity_points: int = 4096  # per step, over the whole box (the "prior" region draws its share of them)
    # where the sparsity points are drawn: "box" (the whole box) or "prior" (the cells the occupancy prior
    # allows, e.g. the visual hull; the term is weighted by their share of the box)
    sparsity_region: str = "box"
    # training: drop the samples behind a transmittance below this (0: keep all), found by a no-grad density
    # prepass whose grid lookups the gradient pass reuses (nerfacc's training-time ray termination)
    train_stop_eps: float = 0.0
    c2f_steps: int = 0  # coarse-to-fine: levels switch on over this many steps (0: all from the start)
    c2f_start_levels: int = 4


@dataclass
class FitConfig:
    """Supervised NeRF fitting (``anerf fit``)."""

    preset: str = "vanilla"
    field: FieldConfig = dc_field(default_factory=FieldConfig)
    separate_fine_field: bool = True
    num_samples: int = 64
    num_importance: int = 128
    occupancy: OccupancyConfig = dc_field(default_factory=OccupancyConfig)
    grid: GridConfig = dc_field(default_factory=GridConfig)
    rays_per_batch: int = 1024
    # where training rays are drawn: "all" pixels of the training views, or "prior" (the pixels whose rays can
    # meet a cell the occupancy prior allows; the others render the background exactly and give no gradient);
    # the loss is scaled by their share, so the objective stays the all-pixel mean. "all": the two even out
    # (bench/results/real_scenes/README.md, "Rays only where something can be")
    ray_region: str = "all"
    lr: float = 5e-4
    lr_decay_steps: int = 250_000  # lr * 0.1 ** (step / lr_decay_steps), as nerf-pytorch
    # "steps": the rule above; "budget": the 10x decay spans lr_decay_steps or the whole run, whichever is longer:
    # lr * 0.1 ** min(step / lr_decay_steps, f), f the fraction of the run done (the larger of step / iters and
    # training time / minutes), so a long run ends 10x lower instead of far below
    lr_decay: str = "steps"
    # the factor the lr falls by over lr_decay_steps (or, "budget", by the run's end); nerf-pytorch's decay_rate
    # (a 100x decay fitted lego worse: bench/results/real_scenes/README.md)
    lr_decay_rate: float = 0.1
    adam_eps: float = 1e-8  # Adam's epsilon (instant-NGP's 1e-15 for small fields and grids)
    adam_betas: tuple[float, float] = (0.9, 0.999)  # instant-NGP: (0.9, 0.99) for the grids' sparse gradients
    iters: int | None = 200_000  # None: no iteration bound (the time budget `minutes` ends the run)
    minutes: float | None = None  # wall-clock training budget (ends the run when reached before iters)
    precision: str = "fp32"  # or "bf16" (autocast of the field; compositing stays fp32)
    compile: bool = False  # torch.compile of the field (bench/results/precision.md: slower on this CPU)
    background: str = "auto"  # auto: alpha_background when images have alpha, else none; white/black/random
    # what "auto" trains images with alpha over: "white", "black", or "random" (a random colour per ray, white
    # at evaluation: a field cannot pass a fixed background colour off as density, instant-NGP's choice)
    alpha_background: str = "white"
    downscale: float = 1.0
    train_views: int | None = None  # fit on this many training views, spread evenly (sparse-view runs)
    eval_every: int = 2500
    eval_at_seconds: tuple[float, ...] = ()  # also evaluate when the training time passes each of these
    eval_views: int = 8
    log_every: int = 100
    checkpoint_every: int = 2500
    render_chunk: int = 4096
    final_renders: bool = True  # test-view renders and an orbit GIF when training ends
    progress_renders: bool = True  # the first test view as rendered at each evaluation: progress/step_NNNNNNN.png
    perturb: bool = True  # jittered samples along rays while training (False: deterministic, e.g. tests)
    # training rays through a uniform random point of their pixel, not its centre; off, as a pixel of a
    # downscaled image is an area average whose spread is noise to the fit (bench/results/real_scenes/README.md)
    pixel_jitter: bool = False
    # evaluation renders s x s rays per pixel (a stratified grid of sub-pixel centres) and averages them, the
    # box filter the images were made with; s^2 the rays (render / eval of a run use it too)
    eval_supersample: int = 1
    # "auto": the box of the visual hull of the training silhouettes when the images have alpha (the grids, rays
    # and occupancy grid live in it; faster early, lower later: bench/results/real_scenes/README.md, "hull box");
    # "file": the dataset's box (its aabb, or +-1.5 for Blender)
    scene_box: str = "file"
    hull_resolution: int = 64  # cells per axis of the hull that decides the "auto" box
    adversarial_weight: float = 0.0  # > 0: GAN loss of rendered vs real patches (the paper's Figure 6)
    adversarial_patch: int = 16
    adversarial_batch: int = 2
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def validate(self) -> FitConfig:
        """Check the settings; returns the config. Raises ``ValueError`` naming the field."""
        check_setting_types("FitConfig", self)
        check_seed("FitConfig.seed", self.seed)
        check_budget("FitConfig", self.iters, self.minutes)
        check_choice("FitConfig.field.kind", self.field.kind, ("mlp", "grid"))
        check_choice("FitConfig.field.density_activation", self.field.density_activation, DENSITY_ACTIVATIONS)
        check_choice("FitConfig.precision", self.precision, ("fp32", "bf16"))
        check_choice("FitConfig.scene_box", self.scene_box, ("file", "auto"))
        check_choice("FitConfig.lr_decay", self.lr_decay, ("steps", "budget"))
        check_choice("FitConfig.ray_region", self.ray_region, ("all", "prior"))
        check_choice("FitConfig.occupancy.prior", self.occupancy.prior, ("box", "hull"))
        check_choice("FitConfig.grid.encoding", self.grid.encoding, ("hash", "vm", "auto"))
        check_int("FitConfig.grid.vm_components", self.grid.vm_components, minimum=1)
        check_int("FitConfig.grid.vm_scales", self.grid.vm_scales, minimum=1)
        check_positive("FitConfig.grid.vm_init_scale", self.grid.vm_init_scale)
        check_choice("FitConfig.grid.sparsity_region", self.grid.sparsity_region, ("box", "prior"))
        if not 0.0 <= self.grid.train_stop_eps < 1.0:
            raise ValueError(f"FitConfig.grid.train_stop_eps must be in [0, 1), got {self.grid.train_stop_eps}")
        check_int("FitConfig.hull_resolution", self.hull_resolution, minimum=1)
        check_choice("FitConfig.background", self.background, ("auto", "white", "black", "random", "none"))
        check_choice("FitConfig.alpha_background", self.alpha_background, ("white", "black", "random"))
        check_band("FitConfig.field.pos_bands", self.field.pos_bands)
        check_auto_bool("FitConfig.field.view_dependent", self.field.view_dependent)
        if self.grid.distortion_weight != "auto":
            check_nonnegative("FitConfig.grid.distortion_weight", self.grid.distortion_weight)
        if self.grid.sparsity_weight != "auto":
            check_nonnegative("FitConfig.grid.sparsity_weight", self.grid.sparsity_weight)
        if self.grid.features_per_level != "auto":
            check_int("FitConfig.grid.features_per_level", self.grid.features_per_level, minimum=1)
        if self.occupancy.resolution != "auto":
            check_int("FitConfig.occupancy.resolution", self.occupancy.resolution, minimum=1)
        check_positive("FitConfig.occupancy.cell_px", self.occupancy.cell_px)
        # the marching step: step_ratio pixel footprints (occupancy), step_cells finest cells (grid)
        check_positive("FitConfig.occupancy.step_ratio", self.occupancy.step_ratio)
        check_positive("FitConfig.grid.step_cells", self.grid.step_cells)
        check_positive("FitConfig.grid.finest_cell_px", self.grid.finest_cell_px)
        check_nonnegative("FitConfig.grid.grid_lr", self.grid.grid_lr)
        check_int("FitConfig.occupancy.auto_min_resolution", self.occupancy.auto_min_resolution, minimum=1)
        check_int("FitConfig.occupancy.auto_max_resolution", self.occupancy.auto_max_resolution,
                  minimum=self.occupancy.auto_min_resolution)
        for name in ("num_samples", "rays_per_batch", "lr_decay_steps", "log_every", "eval_every", "checkpoint_every",
                     "render_chunk", "eval_views", "eval_supersample"):
            check_int(f"FitConfig.{name}", getattr(self, name), minimum=1)
        check_int("FitConfig.num_importance", self.num_importance, minimum=0)
        check_positive("FitConfig.lr", self.lr)
        if not 0.0 < self.lr_decay_rate <= 1.0:
            raise ValueError(f"FitConfig.lr_decay_rate must be in (0, 1], got {self.lr_decay_rate}")
        check_positive("FitConfig.adam_eps", self.adam_eps)
        check_betas("FitConfig.adam_betas", self.adam_betas)
        check_positive("FitConfig.downscale", self.downscale)
        if self.train_views is not None:
            check_int("FitConfig.train_views", self.train_views, minimum=1)
        check_setting_types("FitConfig", self, finite=True)
        return self


#: the nested sections of a FitConfig and their classes (config.json: one mapping each)
FIT_SECTIONS: dict[str, type] = {"field": FieldConfig, "occupancy": OccupancyConfig, "grid": GridConfig}


def fit_config_of(d: dict[str, Any]) -> FitConfig:
    """The :class:`FitConfig` of a complete plain dict (:meth:`FitConfig.to_dict`'s form; lists for tuples).

    Raises:
        ValueError: naming keys no setting has.
    """
    d = dict(d)
    known = {f.name for f in dataclasses.fields(FitConfig)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"config has unknown keys: {sorted(unknown)}")
    sections = {name: cls(**d.pop(name, {})) for name, cls in FIT_SECTIONS.items()}
    sections["field"].skips = tuple(sections["field"].skips)
    for key in ("eval_at_seconds", "adam_betas"):
        if key in d:
            d[key] = tuple(d[key])
    return FitConfig(**sections, **d)
