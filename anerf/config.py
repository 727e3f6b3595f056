"""Dataclass configs with named presets, saved next to every run so it can be reproduced.

``"auto"`` values are derived from the data when a run starts (see :mod:`anerf.train.fit`):
PE bands from the pixel footprint, view dependence from the dataset's multiview colour
consistency, background from the images' alpha, marching step from the pixel footprint.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass
from dataclasses import field as dc_field
from typing import Any

__all__ = ["FieldConfig", "OccupancyConfig", "GridConfig", "FitConfig", "FIT_PRESETS", "fit_preset", "config_from_dict",
           "GanConfig", "TriplaneConfig", "PlatonicConfig", "HologanConfig", "GAN_PRESETS", "gan_preset", "gan_config_from_dict", "apply_overrides"]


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
    # vector-matrix factors (anerf.models.fields.encodings.vector_matrix), vm_scales scales (each half the cells of the next, the
    # finest at finest_resolution) of vm_components plane-line pairs; "auto": vm in a box, hash in NDC
    encoding: str = "hash"
    num_levels: int = 8
    vm_scales: int = 2
    vm_components: int = 16
    vm_init_scale: float = 0.1  # factors start N(0, this^2) (a product of zeros has no gradient)
    # or "auto": 4 in NDC (forward-facing scenes fill half their box and stay underfit), 2 in a box, where a
    # wider table row costs more (Adam, zeroing) than it gives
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
    # distortion loss empties a forward-facing frustum; there the term cost a fifth of a step for nothing)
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
    # where training rays are drawn: "all" pixels of the training views, or "prior" (the pixels whose rays
    # can meet a cell the occupancy prior allows; the others render the background exactly and give no
    # gradient); the photometric loss is scaled by their share, so the objective stays the all-pixel mean.
    # Lego's hull: 40 % of the rays. Side by side for 30 minutes with 1024 such rays a step: 33.60 against the
    # preset's 33.63 dB (13747 against 16254 steps): more of each step's rays carry a gradient, the steps cost
    # more, and the two even out, so "all" stays the default
    ray_region: str = "all"
    lr: float = 5e-4
    lr_decay_steps: int = 250_000  # lr * 0.1 ** (step / lr_decay_steps), as nerf-pytorch
    # "steps": the rule above; "budget": the 10x decay spans lr_decay_steps or the whole run, whichever is longer:
    # lr * 0.1 ** min(step / lr_decay_steps, f), f the fraction of the run done (the larger of step / iters and
    # training time / minutes), so a long run ends 10x lower instead of far below
    lr_decay: str = "steps"
    # the factor the lr falls by over lr_decay_steps (or, "budget", by the run's end); nerf-pytorch's
    # decay_rate. Lego, 10 minutes of the grid preset: 0.01 gave 31.66 dB, the run beside it (the sparsity
    # term off, level with the preset) 32.74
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
    # training rays through a uniform random point of their pixel, not its centre: a pixel of a downscaled
    # image (lego 200 px: the mean of 4 x 4 pixels of the 800 px render) is an area average. Off: on lego
    # after 10 minutes 31.26 against 32.79 dB side by side (the spread of the colour over a pixel is noise
    # to the fit, train PSNR 28.0 against 33.6; the grids' finest cells are 0.7 pixel at the object)
    pixel_jitter: bool = False
    # evaluation renders s x s rays per pixel (a stratified grid of sub-pixel centres) and averages them,
    # the box filter the images were made with; s^2 the rays (render / eval of a run use it too). Lego after
    # 10 minutes: 32.88 / 32.76 dB at s = 2 / 3 against 32.79 at 1, for 3.3x / 6.7x the evaluation time
    eval_supersample: int = 1
    # "auto": the box of the visual hull of the training silhouettes when the images have alpha (the grids,
    # rays and occupancy grid live in it; coarser grids, as the footprint is measured nearer the object:
    # lego 200 px faster to 10 minutes but 0.6 dB lower at 30, the 64 px chair 0.45 dB lower after 3 minutes,
    # bench/results/real_scenes/README.md); "file": the dataset's box (its aabb, or +-1.5 for Blender)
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
        _check_budget("FitConfig", self.iters, self.minutes)
        _check_choice("FitConfig.field.kind", self.field.kind, ("mlp", "grid"))
        _check_choice("FitConfig.field.density_activation", self.field.density_activation, _DENSITY_ACTIVATIONS)
        _check_choice("FitConfig.precision", self.precision, ("fp32", "bf16"))
        _check_choice("FitConfig.scene_box", self.scene_box, ("file", "auto"))
        _check_choice("FitConfig.lr_decay", self.lr_decay, ("steps", "budget"))
        _check_choice("FitConfig.ray_region", self.ray_region, ("all", "prior"))
        _check_choice("FitConfig.occupancy.prior", self.occupancy.prior, ("box", "hull"))
        _check_choice("FitConfig.grid.encoding", self.grid.encoding, ("hash", "vm", "auto"))
        _check_int("FitConfig.grid.vm_components", self.grid.vm_components, minimum=1)
        _check_int("FitConfig.grid.vm_scales", self.grid.vm_scales, minimum=1)
        _check_positive("FitConfig.grid.vm_init_scale", self.grid.vm_init_scale)
        _check_choice("FitConfig.grid.sparsity_region", self.grid.sparsity_region, ("box", "prior"))
        if not 0.0 <= self.grid.train_stop_eps < 1.0:
            raise ValueError(f"FitConfig.grid.train_stop_eps must be in [0, 1), got {self.grid.train_stop_eps}")
        _check_int("FitConfig.hull_resolution", self.hull_resolution, minimum=1)
        _check_choice("FitConfig.background", self.background, ("auto", "white", "black", "random", "none"))
        _check_choice("FitConfig.alpha_background", self.alpha_background, ("white", "black", "random"))
        _check_band("FitConfig.field.pos_bands", self.field.pos_bands)
        _check_auto_bool("FitConfig.field.view_dependent", self.field.view_dependent)
        if self.grid.distortion_weight != "auto":
            _check_nonnegative("FitConfig.grid.distortion_weight", self.grid.distortion_weight)
        if self.grid.sparsity_weight != "auto":
            _check_nonnegative("FitConfig.grid.sparsity_weight", self.grid.sparsity_weight)
        if self.grid.features_per_level != "auto":
            _check_int("FitConfig.grid.features_per_level", self.grid.features_per_level, minimum=1)
        if self.occupancy.resolution != "auto":
            _check_int("FitConfig.occupancy.resolution", self.occupancy.resolution, minimum=1)
        _check_positive("FitConfig.occupancy.cell_px", self.occupancy.cell_px)
        _check_int("FitConfig.occupancy.auto_min_resolution", self.occupancy.auto_min_resolution, minimum=1)
        _check_int("FitConfig.occupancy.auto_max_resolution", self.occupancy.auto_max_resolution,
                   minimum=self.occupancy.auto_min_resolution)
        for name in ("num_samples", "rays_per_batch", "lr_decay_steps", "log_every", "eval_every", "checkpoint_every",
                     "render_chunk", "eval_views", "eval_supersample"):
            _check_int(f"FitConfig.{name}", getattr(self, name), minimum=1)
        _check_int("FitConfig.num_importance", self.num_importance, minimum=0)
        _check_positive("FitConfig.lr", self.lr)
        if not 0.0 < self.lr_decay_rate <= 1.0:
            raise ValueError(f"FitConfig.lr_decay_rate must be in (0, 1], got {self.lr_decay_rate}")
        _check_positive("FitConfig.adam_eps", self.adam_eps)
        _check_betas("FitConfig.adam_betas", self.adam_betas)
        _check_positive("FitConfig.downscale", self.downscale)
        if self.train_views is not None:
            _check_int("FitConfig.train_views", self.train_views, minimum=1)
        return self


def _fast() -> FitConfig:
    # CPU-friendly: a small field, auto bands, occupancy skipping, no fine pass.
    return FitConfig(
        preset="fast",
        field=FieldConfig(pos_bands="auto", dir_bands=2, width=64, depth=3, skips=(), color_width=32,
                          view_dependent="auto", density_activation="trunc_exp"),
        separate_fine_field=False, num_samples=48, num_importance=0,
        occupancy=OccupancyConfig(enabled=True, resolution=32, update_every=16, warmup_steps=128),
        rays_per_batch=1024, lr=5e-3, adam_eps=1e-15, lr_decay_steps=20_000, iters=20_000, eval_every=500, eval_views=8,
        log_every=50, checkpoint_every=500, render_chunk=8192,
    )


def _vanilla() -> FitConfig:
    # NeRF paper / nerf-pytorch defaults: 8 x 256, L = 10 / 4, 64 + 128 samples, 1024 rays, lr 5e-4.
    return FitConfig(preset="vanilla")


def _grid() -> FitConfig:
    # Multi-resolution grids (dense up to 100^3 vertices, hashed above) + a tiny decoder, packed
    # occupancy marching at one finest cell (2 pixel footprints) per step through an occupancy grid of
    # 8-footprint cells (32^3 for a 64 px chair, 73^3 for lego 200 px, 32^3 in NDC); 2048 rays per step
    # amortise the per-step cost of the tables; levels switch on over the first 300 steps.
    # Grids overfit small images: without the sparsity term and the faster lr decay, test PSNR on
    # the 64 px chair peaked at ~2.4k steps and fell 1.6 dB by 5k while empty space filled up
    # (occupied cells 4 % -> 22 %, samples per ray 3 -> 16); with them it stays flat to 6k+. The sparsity
    # points are drawn where the occupancy prior lets the field be seen (lego's hull: 8 % of its box), at
    # the same density: 1.12x (lego) and 1.33x (chair) the steps in the same time, the same curves.
    # The lr decay spans 5k steps or the whole run, whichever is longer (lr_decay "budget"): lego 30 min (12.4k
    # steps) 33.89 against 32.89 dB with the 5k-step decay, side by side; fern's loaded 30 min (2.9k steps) kept
    # the 5k-step decay's 23.73 dB, which the 10x-over-the-run decay cut to 23.09; the chair's 3 minutes are ~5k steps.
    # 4 features per level in NDC, 2 in a box: fern 30 min 24.37 against 24.04 dB side by side; lego 8 min 32.06
    # against 32.20 (the wider rows double the tables' Adam and zeroing time).
    # A 32-wide decoder (density and colour heads; instant-NGP's are 64): on this CPU its small matrix products
    # cost a fifth of a step; half as wide gives 1.2-1.5x the steps, lego / fern 0.3-3.3 dB higher up to 10 minutes
    # and level at 30, the 64 px chair level from 30 s on (0.4-0.6 dB lower at 10 s)
    # (bench/results/real_scenes/README.md, "A 32-wide decoder").
    # TensoRF's vector-matrix factors in a box (two scales of 16 plane-line pairs), the hash grids in NDC: lego 30
    # min alone 35.04 and 34.97 dB (two seeds) against 33.84, 10 min beside another run 33.40 against 32.83; the
    # 64 px chair 38.47 against 38.10 at 3 min (bench/results/real_scenes/README.md, "Vector-matrix factors").
    return FitConfig(
        preset="grid",
        field=FieldConfig(kind="grid", dir_bands=2, view_dependent="auto", density_activation="trunc_exp"),
        grid=GridConfig(encoding="auto", c2f_steps=300, c2f_start_levels=4, sparsity_weight="auto",
                        sparsity_region="prior", distortion_weight="auto", features_per_level="auto", hidden_width=32,
                        color_width=32),
        separate_fine_field=False, num_samples=48, num_importance=0,
        occupancy=OccupancyConfig(enabled=True, resolution="auto", update_every=8, warmup_steps=128, prior="hull"),
        rays_per_batch=2048, lr=5e-3, adam_eps=1e-15, lr_decay="budget", lr_decay_steps=5_000, iters=20_000,
        eval_every=500, eval_views=8, log_every=50, checkpoint_every=500, render_chunk=8192,
    )


FIT_PRESETS = {"fast": _fast, "vanilla": _vanilla, "grid": _grid}


def fit_preset(name: str) -> FitConfig:
    if name not in FIT_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(FIT_PRESETS)}")
    return FIT_PRESETS[name]()


def config_from_dict(d: dict[str, Any]) -> FitConfig:
    """Rebuild a :class:`FitConfig` from :meth:`FitConfig.to_dict` output (``config.json``).

    A top-level setting the dict lacks (a file written before the setting existed) takes the value of
    the dict's ``preset``, so an older run reads back as it ran (``adam_eps``: 1e-15 for ``fast``)."""
    d = dict(d)
    if d.get("preset") in FIT_PRESETS:
        named = dataclasses.asdict(FIT_PRESETS[d["preset"]]())
        d = {**{k: v for k, v in named.items() if k not in ("field", "occupancy", "grid")}, **d}
    fld = FieldConfig(**{**d.pop("field", {})})
    fld.skips = tuple(fld.skips)
    occ = OccupancyConfig(**d.pop("occupancy", {}))
    grid = GridConfig(**d.pop("grid", {}))
    for key in ("eval_at_seconds", "adam_betas"):
        if key in d:
            d[key] = tuple(d[key])
    known = {f.name for f in dataclasses.fields(FitConfig)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"config has unknown keys: {sorted(unknown)}")
    return FitConfig(field=fld, occupancy=occ, grid=grid, **d)


# --------------------------------------------------------------------------- adversarial training
@dataclass
class TriplaneConfig:
    """Tri-plane generator (``model = "triplane"``, :mod:`anerf.models.gan.triplane`)."""

    features: int = 16  # channels per plane
    plane_resolution: int | str = "auto"  # or a power of two; auto: the image resolution (>= 16)
    base_channels: int = 128  # channels of the 4 x 4 start of the plane CNN
    mapping_width: int = 128
    hidden: int = 32  # width of the decoders' shared layer
    solid_start: bool = True  # learned opaque blob in the middle of the box at initialisation
    blob_radius: float = 0.6  # box units
    blob_sharpness: float = 25.0  # raw density added per box unit inside the blob
    blob_fade: float | None = None  # fade the blob out over this fraction of the run (None: it stays, learned)
    bounded_planes: bool = False  # planes through tanh (no runaway feature growth, no saturated colour bands)
    plane_tv: float = 0.0  # weight of the planes' total variation in G's loss (smooth colour and density; 0: off)


@dataclass
class PlatonicConfig:
    """Platonic GAN voxel generator (``model = "platonicgan"``, :mod:`anerf.models.gan.platonicgan`).

    The paper's grid is 64^3 from a 200-d code; 32^3 here is the CPU size (one voxel per pixel
    footprint at 32 px), 64 for GPUs (``chairs64-platonicgan``)."""

    grid_resolution: int = 32  # voxels per axis: 4 * 2^k (3D transposed convs from 4^3)
    base_channels: int = 128  # channels of the 4^3 start, halved per upsampling (floor 16)
    projection: str = "emission_absorption"  # or "absorption_only", "visual_hull" (the paper's three)
    density_bias: float = -1.0  # raw density offset: softplus(-1) = 0.31 per box unit at initialisation


@dataclass
class HologanConfig:
    """HoloGAN generator (``model = "hologan"``, :mod:`anerf.models.gan.hologan`).

    The paper (64 px): a 4^3 x 512 constant, 3D deconvs to 16^3 x 64, two 3D convs after the
    rotation, projection to 16^2 x 1024, 2D deconvs to 64 px. CPU size at 32 px: 4^3 x 128 ->
    16^3 x 32, projection to 16^2 x 256, one 2D deconv to 32 px."""

    base_channels: int = 128  # channels of the learned 4^3 constant
    volume_resolution: int = 16  # side of the rotated feature volume (4 * 2^k)
    volume_channels: int = 32  # channels of the rotated volume
    projection_channels: int = 256  # channels after the projection unit's 1 x 1 conv
    image_channels: int = 64  # channels at the output resolution (doubled per coarser 2D level, capped)


@dataclass
class GanConfig:
    """Adversarial training of the 3D-aware generator (``anerf train``); GRAF defaults.

    The generator field takes ``[gamma(x), z_shape]`` in its trunk and ``z_app`` in its colour
    head; the discriminator sees ``patch_size`` x ``patch_size`` patches whose scale is drawn
    in ``[s_min(step), max_scale]`` with ``s_min = max(min_scale, max_scale * exp(-3 *
    (step // 1000) * scale_anneal))`` (GRAF's schedule), and the density noise decays linearly
    to 0 over ``density_noise_steps``.
    """

    preset: str = "chairs64"
    model: str = "anerf"  # "anerf" (3D-aware) or "gan2d" (the 2D baseline)
    resolution: int = 64
    field: FieldConfig = dc_field(default_factory=lambda: FieldConfig(
        pos_bands=10, dir_bands=4, width=256, depth=8, skips=(), color_width=128, view_dependent=True))
    shape_dim: int = 128
    appearance_dim: int = 128
    num_samples: int = 64
    num_importance: int = 0
    patch_size: int = 32
    min_scale: float = 0.25
    max_scale: float = 1.0
    scale_anneal: float = 0.0025
    density_noise: float = 1.0
    density_noise_steps: int = 5000
    pe_warmup_steps: int = 0  # coarse-to-fine positional encoding (BARF window) over this many steps
    # Schedules sized to the run: fractions of the planned images (iters x batch, or the time budget x
    # the measured image rate); when set they replace the step counts above.
    pe_warmup_fraction: float | None = None
    density_noise_fraction: float | None = None
    triplane: TriplaneConfig = dc_field(default_factory=TriplaneConfig)
    full_frames: bool = False  # the discriminator sees whole images (no patch lattice); patch_size = resolution
    blur_sigma: float = 0.0  # px: Gaussian blur of D's inputs (real and fake) at the start (EG3D) ...
    blur_fraction: float = 0.33  # ... faded out linearly over this fraction of the planned images
    pose_source: str = "prior"  # "prior" (the pose sampler) or "data" (uniform over the real poses)
    opacity_prior: float = 0.0  # weight of mean 4 o (1 - o) over rendered pixels (pushes opacity to 0 or 1) ...
    opacity_prior_fraction: float = 0.5  # ... ramped in linearly over this fraction of the run
    # weight of (mean opacity of G's batch - the real images' foreground fraction)^2: the data says how
    # much of the frame objects cover, so neither an empty box nor one filled with background-coloured
    # density (which D cannot see) is free (posed data with a known background only)
    coverage_prior: float = 0.0
    # weight of MSGAN's mode-seeking term 1 / (mean |G(z1) - G(z2)| / |z1 - z2|) on G's RGB and opacity
    # (pairs within the batch): distinct codes must give distinct objects (0: off)
    mode_seeking: float = 0.0
    d_pose_conditioned: bool = False  # projection discriminator conditioned on the camera pose (EG3D)
    disc_minibatch_std: int = 0  # StyleGAN's minibatch-std channel in D (group size; 0: off)
    disc_alpha: bool = False  # D also sees the silhouette: real masks / rendered opacity as a 4th channel (GET3D)
    perturb: bool = True  # jittered sample positions along rays (False: deterministic, e.g. for tests)
    disc_channels: int = 64
    disc_max_channels: int = 512
    disc_norm: str = "spectral"
    gan2d_channels: int = 64  # 2D baseline only
    optimizer: str = "rmsprop"  # or "adam"
    adam_betas: tuple[float, float] = (0.0, 0.99)
    lr_g: float = 5e-4
    lr_d: float = 1e-4
    r1_weight: float = 10.0  # loss += r1_weight * E ||grad_x D(x)||^2 (GAN_stability / GRAF convention)
    r1_every: int = 1  # lazy R1: every k-th D step, weight x k
    # D steps only while D's accuracy on the step's real + fake batch (logit > 0 real, < 0 fake) is at most
    # this (Platonic GAN's recipe; None: every step); the accuracy is all-reduced, so every rank agrees
    d_accuracy_gate: float | None = None
    g_steps: int = 1  # G steps per D step (HoloGAN: 2), each on fresh latents and poses
    platonic: PlatonicConfig = dc_field(default_factory=PlatonicConfig)
    hologan: HologanConfig = dc_field(default_factory=HologanConfig)
    batch_size: int = 8
    ema_decay: float = 0.999
    # EG3D / StyleGAN2 EMA in images: half-life min(ema_kimg * 1000, ema_rampup * images seen); None: ema_decay
    ema_kimg: float | None = None
    ema_rampup: float = 0.05
    use_positional_encoding: bool = True  # ablation: --no-positional-encoding (raw xyz, 0 bands)
    use_latent: bool = True  # ablation: --no-latent (one shared field)
    adversarial: bool = True  # ablation: --no-adversarial (MSE to real views at their poses; posed data only)
    precision: str = "fp32"  # or "bf16": autocast of G's field (bench: reproduce/README.md, precision table)
    compile: bool = False  # torch.compile of G's field
    iters: int | None = 200_000  # None: no iteration bound (the time budget `minutes` ends the run)
    minutes: float | None = None
    # the camera model, when the preset knows it better than the data layout does (None: the data's;
    # image folders: a Gaussian about the frontal view at 12 deg): a make_pose_sampler spec
    # {"name", "options"} and the horizontal field of view in degrees
    pose_prior: dict[str, Any] | None = None
    fov_deg: float | None = None
    log_every: int = 50
    sample_every: int = 500
    eval_every: int = 1000  # KID / MMD of EMA samples vs real images
    eval_samples: int = 256
    checkpoint_every: int = 500
    max_images: int | None = None
    render_chunk: int = 16384
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def validate(self) -> GanConfig:
        """Check the settings; returns the config. Raises ``ValueError`` naming the field at fault
        (``GanConfig.patch_size: ...``). Whether ``model`` is registered is the registry's check."""
        w = "GanConfig"
        _check_budget(w, self.iters, self.minutes)
        for name in ("resolution", "patch_size", "num_samples", "batch_size", "r1_every", "g_steps", "log_every",
                     "sample_every", "checkpoint_every", "eval_samples", "render_chunk", "disc_channels",
                     "disc_max_channels", "gan2d_channels"):
            _check_int(f"{w}.{name}", getattr(self, name), minimum=1)
        for name in ("shape_dim", "appearance_dim", "num_importance", "eval_every", "pe_warmup_steps",
                     "density_noise_steps", "disc_minibatch_std"):
            _check_int(f"{w}.{name}", getattr(self, name), minimum=0)
        if self.resolution < 4:
            raise ValueError(f"{w}.resolution: must be >= 4, got {self.resolution}")
        if not self.full_frames and self.patch_size > self.resolution:  # full frames: D sees whole images
            raise ValueError(f"{w}.patch_size: {self.patch_size} is larger than the images ({w}.resolution "
                             f"{self.resolution})")
        if not 0.0 < self.min_scale <= self.max_scale <= 1.0:
            raise ValueError(f"{w}.min_scale / max_scale: need 0 < min_scale <= max_scale <= 1, got "
                             f"{self.min_scale} / {self.max_scale}")
        _check_choice(f"{w}.optimizer", self.optimizer, ("rmsprop", "adam"))
        _check_choice(f"{w}.pose_source", self.pose_source, ("prior", "data"))
        _check_choice(f"{w}.disc_norm", self.disc_norm, ("spectral", "instance", "spectral+instance", "none"))
        _check_choice(f"{w}.precision", self.precision, ("fp32", "bf16"))
        _check_choice(f"{w}.field.density_activation", self.field.density_activation, _DENSITY_ACTIVATIONS)
        _check_band(f"{w}.field.pos_bands", self.field.pos_bands)
        _check_auto_bool(f"{w}.field.view_dependent", self.field.view_dependent)
        _check_choice(f"{w}.platonic.projection", self.platonic.projection,
                      ("emission_absorption", "absorption_only", "visual_hull"))
        if self.triplane.plane_resolution != "auto":
            _check_power_of_two(f"{w}.triplane.plane_resolution", self.triplane.plane_resolution, 8)
        _check_betas(f"{w}.adam_betas", self.adam_betas)
        for name in ("lr_g", "lr_d"):
            _check_positive(f"{w}.{name}", getattr(self, name))
        for name in ("r1_weight", "density_noise", "blur_sigma", "opacity_prior", "coverage_prior", "mode_seeking",
                     "scale_anneal"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{w}.{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("pe_warmup_fraction", "density_noise_fraction", "blur_fraction", "opacity_prior_fraction",
                     "ema_decay"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value <= 1.0:
                raise ValueError(f"{w}.{name}: must lie in [0, 1], got {value}")
        if self.pose_prior is not None and (not isinstance(self.pose_prior, dict) or set(self.pose_prior)
                                            != {"name", "options"}):
            raise ValueError(f"{w}.pose_prior: expected {{'name': ..., 'options': {{...}}}} or None, "
                             f"got {self.pose_prior!r}")
        gate = self.d_accuracy_gate  # D's accuracy is in [0, 1]: a gate below 0 never steps D, 1 always does
        if gate is not None and (isinstance(gate, bool) or not isinstance(gate, (int, float)) or not math.isfinite(gate)):
            raise ValueError(f"{w}.d_accuracy_gate: must be a number or None, got {gate!r}")
        if self.fov_deg is not None and not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"{w}.fov_deg: must lie in (0, 180) degrees, got {self.fov_deg}")
        return self


_DENSITY_ACTIVATIONS = ("softplus", "trunc_exp")


def _check_budget(where: str, iters: int | None, minutes: float | None) -> None:
    if iters is None and minutes is None:
        raise ValueError(f"{where}.iters: None (no iteration bound) needs a time budget ({where}.minutes); "
                         "with neither the run would never end")
    if iters is not None:  # 0: a run that only writes its initial state
        _check_int(f"{where}.iters", iters, minimum=0)
    if minutes is not None and not minutes > 0:
        raise ValueError(f"{where}.minutes: must be > 0, got {minutes}")


def _check_int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name}: must be an integer >= {minimum}, got {value!r}")


def _check_betas(name: str, value: Any) -> None:
    if len(value) != 2 or not all(0.0 <= b < 1.0 for b in value):
        raise ValueError(f"{name}: need two numbers in [0, 1), got {value}")


def _check_nonnegative(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
        raise ValueError(f"{name}: must be a number >= 0, got {value!r}")


def _check_positive(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ValueError(f"{name}: must be a number > 0, got {value!r}")


def _check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name}: must be one of {', '.join(map(repr, choices))}, got {value!r}")


def _check_band(name: str, value: Any) -> None:
    if value != "auto":
        _check_int(name, value, minimum=0)


def _check_auto_bool(name: str, value: Any) -> None:
    if value != "auto" and not isinstance(value, bool):
        raise ValueError(f"{name}: must be true, false or 'auto', got {value!r}")


def _check_power_of_two(name: str, value: Any, minimum: int) -> None:
    _check_int(name, value, minimum=minimum)
    if value & (value - 1):
        raise ValueError(f"{name}: must be a power of two >= {minimum}, got {value}")


def _chairs64() -> GanConfig:
    # GRAF's chairs setting: 64 px, 8 x 256, L 10 / 4, 64 samples, 32 x 32 patches, 128 + 128 latent
    return GanConfig(preset="chairs64")


def _chairs_tiny() -> GanConfig:
    # The demo's preset: the tri-plane recipe below (chairs-tiny-rgb) with D judging the silhouette (RGB + alpha,
    # as GET3D's silhouette discriminator), R1 alone on D (no spectral norm, as StyleGAN2 / EG3D) and a stronger
    # opacity prior against the fog the alpha channel lets in. Third round of issue 13 (bench/results/
    # gan_quality_v3/, 10 minutes alone on 2 threads, beside chairs-tiny-rgb): coverage 0.44 against 0.16,
    # KID 0.0001 against 0.0002 (random-conv) and 0.19 against 0.57 (chairs features), 3D consistency 31.9 dB
    # against 26.0, fog 0.101 (the data's 0.107); the first samples with legs. Nearest-real IoU 0.571 against 0.671.
    # Needs object masks (prepared renders, 3D Chairs): chairs-tiny-rgb trains on image folders.
    cfg = _chairs_tiny_rgb()
    cfg.preset, cfg.disc_alpha, cfg.disc_norm, cfg.opacity_prior = "chairs-tiny", True, "none", 1.0
    return cfg


def _chairs_tiny_silhouette() -> GanConfig:
    # the name chairs-tiny had while it was screened (runs of 2026-12-16 carry it)
    cfg = _chairs_tiny()
    cfg.preset = "chairs-tiny-silhouette"
    return cfg


def _chairs_tiny_mlp() -> GanConfig:
    # The GRAF-like MLP generator at CPU size (the demo's preset before the tri-planes; kept for
    # the reproduction tables and bench/gan_quality.py). Minutes on 2 CPU cores: 32 px, a 4 x 64 field, 24 samples, 16 x 16 patches whose scale
    # reaches [0.5, 1] within ~250 steps (every pixel row gets seen; GRAF's slow anneal would keep
    # the D on a fixed every-other-pixel lattice for the whole run). CAD renders are Lambertian
    # (fixed world lights), so no view dependence. The discriminator is DCGAN-like without
    # spectral norm (with it, this small D barely separated real from fake), Adam (0.5, 0.999),
    # a light R1, and a coarse-to-fine positional encoding over the first 2500 steps (solid, smooth
    # shapes first instead of speckled fog; a 10-minute CPU run ends about half way); measured on
    # the procedural chairs, see the closing note of issue 5.
    return GanConfig(
        preset="chairs-tiny-mlp", resolution=32,
        field=FieldConfig(pos_bands=5, dir_bands=0, width=64, depth=4, skips=(), color_width=64,
                          view_dependent=False),
        shape_dim=32, appearance_dim=16, num_samples=24, patch_size=16, min_scale=0.5, scale_anneal=1.0,
        density_noise=0.5, density_noise_steps=500, disc_channels=64, disc_max_channels=256, disc_norm="none",
        optimizer="adam", adam_betas=(0.5, 0.999), lr_g=4e-4, lr_d=1e-3, r1_weight=0.1, batch_size=16,
        pe_warmup_steps=2500, ema_decay=0.99, log_every=20, sample_every=200, eval_every=250, eval_samples=128,
        checkpoint_every=200)


def _celeba64() -> GanConfig:
    # GRAF's CelebA setting (configs/celebA.yaml over its default.yaml): 64 px, the camera on a sphere of
    # radius 9.5..10.5 with a 10 deg field of view, azimuth u in [0, 0.25] (0..90 deg) and v in
    # [0.3290, 0.4564] (polar angle arccos(1 - 2v): 70..85 deg, 5..20 deg above the horizon) of GRAF's
    # sphere parametrisation (the "grafprior" sampler), no white background; the rest is GRAF's default
    # (= chairs64). GRAF's fixed near / far (7.5 / 12.5) are not taken over: rays here are bounded by the
    # object box [-1, 1]^3 (9..11 along the central ray), which a 10 deg view at radius 10 fills.
    return GanConfig(preset="celeba64", fov_deg=10.0,
                     pose_prior={"name": "grafprior", "options": {
                         "radius": [9.5, 10.5], "u_range": [0.0, 0.25],
                         "v_range": [0.32898992833716556, 0.45642212862617093]}})


def _chairs_tiny_rgb() -> GanConfig:
    # chairs-tiny's base, the demo's preset until 2026-12-17 (D sees RGB only; trains on image folders too): the tri-plane generator at 32 px, full frames, solid start, the data's poses,
    # schedules sized to the run, and two priors that the data decides (bench/results/gan_quality):
    # without the opacity prior the short run ended in fog, without the coverage prior G filled the box
    # with background-coloured density (invisible to D) or emptied it. First tuning round on the demo's
    # chairs (1-thread runs of 5 min, closing note of issue 13): Adam 2e-4 / 2e-4 with spectral norm and R1 10
    # kept D(real) near 0.55 where Adam 1e-3 without them collapsed G to nothing within 20 steps;
    # batch 8 (0.23 s/it on 2 cores) instead of 16 (0.65 s/it) gives 2.8x the iterations per minute.
    # No blur of D's inputs: EG3D's 2 px fading blur made the 10-minute run worse on every measure
    # (bench/results/gan_quality: rows ref and no-blur); chairs64-triplane keeps it for long runs.
    # Second round (800-step 1-thread runs, closing note of issue 13): tanh-bounded planes (unbounded,
    # the features grew to std 50 and every surface showed saturated rainbow bands), a minibatch-std
    # channel in D, and 5e-4 for G and D (with the He-initialised plane CNN): KID 0.0002 against 0.0003,
    # semi-transparent pixels 0.074 against 0.062, coverage 0.27 against 0.17, single-coloured objects.
    # Tried and dropped there: R1 0.5 (KID 5x worse), MSGAN's mode seeking 0.3 and plane TV 1e-3 (fog).
    return GanConfig(
        preset="chairs-tiny-rgb", model="triplane", resolution=32, full_frames=True, patch_size=32,
        min_scale=1.0, max_scale=1.0, shape_dim=64, appearance_dim=16, num_samples=24,
        triplane=TriplaneConfig(features=16, base_channels=128, mapping_width=128, hidden=32, bounded_planes=True),
        disc_minibatch_std=4,
        density_noise=0.5, density_noise_fraction=0.1, blur_sigma=0.0, blur_fraction=0.33,
        pose_source="data", opacity_prior=0.3, opacity_prior_fraction=0.1, coverage_prior=10.0,
        disc_channels=64, disc_max_channels=256, disc_norm="spectral",
        optimizer="adam", adam_betas=(0.5, 0.999), lr_g=5e-4, lr_d=5e-4, r1_weight=10.0, batch_size=8,
        ema_kimg=5.0, ema_rampup=0.05, log_every=20, sample_every=200, eval_every=250, eval_samples=128,
        checkpoint_every=200)


def _chairs64_triplane() -> GanConfig:
    # The tri-plane generator at GRAF's chairs size for GPUs: 64 px full frames, 64 samples, 32-channel planes
    cfg = _chairs_tiny()  # with its silhouette D and R1 alone, as EG3D's D
    cfg.preset, cfg.resolution, cfg.patch_size, cfg.num_samples = "chairs64-triplane", 64, 64, 64
    cfg.shape_dim, cfg.appearance_dim = 128, 128
    cfg.triplane = TriplaneConfig(features=32, base_channels=256, mapping_width=256, hidden=64, bounded_planes=True)
    cfg.disc_max_channels, cfg.batch_size, cfg.blur_sigma, cfg.lr_g, cfg.lr_d = 512, 32, 4.0, 2.5e-3, 2e-3
    cfg.adam_betas = (0.0, 0.99)  # EG3D's optimiser at batch 32 (re-tune: not run on a GPU yet)
    cfg.iters, cfg.eval_every, cfg.sample_every, cfg.checkpoint_every, cfg.eval_samples = 200_000, 2000, 1000, 1000, 1000
    return cfg


def _chairs_tiny_platonicgan() -> GanConfig:
    # Platonic GAN (Henzler et al. 2019) at CPU size on the demo's collection. Kept from the paper: 3D
    # transposed convs z -> voxels, emission-absorption rendering, a DCGAN-like D, Adam (0.5, 0.9),
    # lr_g 2.5e-3, lr_d 1e-5, D updated only while its accuracy is <= 0.6 (as the issue states the recipe).
    # Adapted: 32^3 voxels and 32 px instead of 64 (CPU), a 4^3 x 128 start (base_channels 128: 256 cost 0.3 s
    # per G forward + backward at batch 8 on one busy core, 128 about half); images rendered along our own pinhole rays through
    # the box (trilinear reads, 48 stratified samples: ~1 per voxel) instead of the paper's orthographic
    # rotate-and-sum; softplus density (DESIGN numerics) instead of a sigmoid; pixel norm instead of batch norm
    # in G (batch statistics would tie a sample to its batch, its chunking and the rank split); D without batch
    # norm (the shared PatchDiscriminator, norm "none"); batch 8; one code of 64 + 16 dims (the demo's split,
    # concatenated) instead of 200; poses from the collection's pose prior; no R1, no density noise, no
    # priors; the loop's EMA generator (EG3D ramp, as the demo) is what samples and metrics see.
    return GanConfig(
        preset="chairs-tiny-platonicgan", model="platonicgan", resolution=32, full_frames=True, patch_size=32,
        min_scale=1.0, max_scale=1.0, shape_dim=64, appearance_dim=16, num_samples=48,
        platonic=PlatonicConfig(grid_resolution=32, base_channels=128), density_noise=0.0,
        pose_source="prior", disc_channels=64, disc_max_channels=256, disc_norm="none",
        optimizer="adam", adam_betas=(0.5, 0.9), lr_g=2.5e-3, lr_d=1e-5, r1_weight=0.0, d_accuracy_gate=0.6,
        batch_size=8, ema_kimg=5.0, ema_rampup=0.05, log_every=20, sample_every=200, eval_every=250,
        eval_samples=128, checkpoint_every=200)


def _chairs_tiny_hologan() -> GanConfig:
    # HoloGAN (Nguyen-Phuoc et al. 2019) at CPU size. Kept: a learned 4^3 constant, 3D deconvs with AdaIN
    # from z, rigid rotation of the feature volume by the camera's azimuth / elevation (trilinear), the
    # projection unit (depth folded into channels, 1 x 1 conv), 2D deconvs with AdaIN, a spectral-norm +
    # instance-norm D, Adam 1e-4 (0.5, 0.999), two G steps per D step, poses from the collection's prior.
    # Adapted: 32 px, a 16^3 x 32 volume from a 4^3 x 128 constant, one 2D deconv (HologanConfig); no
    # style discriminator and no latent-reconstruction (identity) loss; batch 8; one 80-d code; the
    # loop's EMA generator (EG3D ramp, as the demo) for samples and metrics; no R1.
    return GanConfig(
        preset="chairs-tiny-hologan", model="hologan", resolution=32, full_frames=True, patch_size=32,
        min_scale=1.0, max_scale=1.0, shape_dim=64, appearance_dim=16, density_noise=0.0, pose_source="prior",
        disc_channels=64, disc_max_channels=256, disc_norm="spectral+instance",
        optimizer="adam", adam_betas=(0.5, 0.999), lr_g=1e-4, lr_d=1e-4, r1_weight=0.0, g_steps=2,
        batch_size=8, ema_kimg=5.0, ema_rampup=0.05, log_every=20, sample_every=200, eval_every=250,
        eval_samples=128, checkpoint_every=200)


def _chairs64_platonicgan() -> GanConfig:
    # The paper's size for GPUs: 64 px, 64^3 voxels, 96 samples per ray (not run here)
    cfg = _chairs_tiny_platonicgan()
    cfg.preset, cfg.resolution, cfg.patch_size, cfg.num_samples = "chairs64-platonicgan", 64, 64, 96
    cfg.platonic = PlatonicConfig(grid_resolution=64, base_channels=256)
    cfg.disc_max_channels, cfg.batch_size = 512, 32
    cfg.iters, cfg.eval_every, cfg.sample_every, cfg.checkpoint_every, cfg.eval_samples = 200_000, 2000, 1000, 1000, 1000
    return cfg


def _chairs64_hologan() -> GanConfig:
    # The paper's size for GPUs: 64 px, 4^3 x 512 constant, 16^3 x 64 volume, 1024 projection channels
    cfg = _chairs_tiny_hologan()
    cfg.preset, cfg.resolution, cfg.patch_size = "chairs64-hologan", 64, 64
    cfg.hologan = HologanConfig(base_channels=512, volume_resolution=16, volume_channels=64,
                                projection_channels=1024, image_channels=64)
    cfg.shape_dim, cfg.appearance_dim, cfg.disc_max_channels, cfg.batch_size = 128, 0, 512, 32
    cfg.iters, cfg.eval_every, cfg.sample_every, cfg.checkpoint_every, cfg.eval_samples = 200_000, 2000, 1000, 1000, 1000
    return cfg


#: the preset ``anerf train --model NAME`` uses when no ``--preset`` is given (models with a recipe of their own)
MODEL_PRESETS = {"platonicgan": "chairs-tiny-platonicgan", "hologan": "chairs-tiny-hologan"}

GAN_PRESETS = {"chairs64": _chairs64, "chairs64-triplane": _chairs64_triplane, "chairs-tiny": _chairs_tiny,
               "chairs-tiny-rgb": _chairs_tiny_rgb,
               "chairs-tiny-mlp": _chairs_tiny_mlp, "chairs-tiny-silhouette": _chairs_tiny_silhouette,
               "celeba64": _celeba64,
               "chairs-tiny-platonicgan": _chairs_tiny_platonicgan, "chairs-tiny-hologan": _chairs_tiny_hologan,
               "chairs64-platonicgan": _chairs64_platonicgan, "chairs64-hologan": _chairs64_hologan}


def gan_preset(name: str) -> GanConfig:
    if name not in GAN_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(GAN_PRESETS)}")
    return GAN_PRESETS[name]()


def gan_config_from_dict(d: dict[str, Any]) -> GanConfig:
    """Rebuild a :class:`GanConfig` from :meth:`GanConfig.to_dict` output (``config.json``)."""
    d = dict(d)
    fld = FieldConfig(**{**d.pop("field", {})})
    fld.skips = tuple(fld.skips)
    if "adam_betas" in d:
        d["adam_betas"] = tuple(d["adam_betas"])
    known = {f.name for f in dataclasses.fields(GanConfig)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"config has unknown keys: {sorted(unknown)}")
    if isinstance(d.get("pose_prior"), dict):
        d["pose_prior"] = dict(d["pose_prior"])
    tri = TriplaneConfig(**d.pop("triplane", {}))
    plat = PlatonicConfig(**d.pop("platonic", {}))
    holo = HologanConfig(**d.pop("hologan", {}))
    return GanConfig(field=fld, triplane=tri, platonic=plat, hologan=holo, **d)


def _parse_value(text: str, current: Any) -> Any:
    low = text.strip().lower()
    # "null" is always None; "none" too, except for a setting whose value is a word, where "none" is
    # one of the words (disc_norm=none: no normalisation)
    if low == "null" or (low == "none" and not isinstance(current, str)):
        return None
    if isinstance(current, bool) or low in ("true", "false"):
        if low not in ("true", "false", "1", "0", "yes", "no", "on", "off"):
            raise ValueError(f"expected a boolean, got {text!r}")
        return low in ("true", "1", "yes", "on")
    if isinstance(current, (tuple, list)):
        return tuple(_parse_value(p, current[0] if current else 0.0) for p in text.split(","))
    for kind in (int, float):
        # "auto": a number or the word (finest_resolution, occupancy.resolution, pos_bands)
        if isinstance(current, kind) or current is None or current == "auto":
            try:
                return kind(text)
            except ValueError:
                continue
    return text


def apply_overrides(config: Any, overrides: list[str]) -> Any:
    """Set ``section.key=value`` strings on a config dataclass in place (``anerf train --set``).

    Values are parsed after the current value's type (bool, int, float, tuple as ``a,b``; ``null`` for
    None, and ``none`` too unless the current value is a string such as ``disc_norm``).

    Raises:
        ValueError: naming the override whose key is unknown or whose value does not parse.
    """
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE, e.g. triplane.solid_start=false")
        key, text = item.split("=", 1)
        target, parts = config, key.strip().split(".")
        for part in parts[:-1]:
            if not dataclasses.is_dataclass(target) or not hasattr(target, part):
                raise ValueError(f"--set {item!r}: unknown section {part!r}")
            target = getattr(target, part)
        name = parts[-1]
        if not dataclasses.is_dataclass(target) or name not in {f.name for f in dataclasses.fields(target)}:
            raise ValueError(f"--set {item!r}: unknown key {key!r}")
        try:
            setattr(target, name, _parse_value(text, getattr(target, name)))
        except ValueError as exc:
            raise ValueError(f"--set {item!r}: {exc}") from None
    return config
