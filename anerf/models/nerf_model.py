"""The model of a supervised fit: field(s), occupancy grid and the per-scene ray settings.

:class:`NeRFModel` is built from a :class:`~anerf.config.FitConfig` and the :class:`FitSettings` a fit
derived from its data (``config.json``'s ``derived``; see :func:`anerf.train.fit.derive_settings`); it
renders rays through :class:`anerf.models.rendering.volume_renderer.VolumeRenderer` (composed by
:meth:`NeRFModel.renderer`).
"""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch

from anerf.config.checks import settings_from_saved
from anerf.geometry.rays import RayBundle
from anerf.models.rendering.volume_renderer import RenderSettings, VolumeRenderer, conditional_field
from anerf.models.rendering.samplers import OccupancySampler, PackedOccupancySampler, PDFSampler, StratifiedSampler

if TYPE_CHECKING:
    from anerf.config import FitConfig

__all__ = ["FitSettings", "NeRFModel", "compile_fields", "grid_encoding_kind", "grid_features_per_level"]


def grid_features_per_level(config: FitConfig, ndc: bool) -> int:
    """``config.grid.features_per_level``, with ``"auto"`` resolved: 4 for NDC (forward-facing) grids, 2 in a box.

    Fern fills about half of its NDC box and is still underfit after 30 minutes (train 24.8 against test
    23.7 dB), so it takes the wider rows; lego fills 5 % of its box, where the doubled tables cost Adam
    and gradient-zeroing time that the rows do not give back (8 minutes: 32.06 against 32.20 dB)."""
    f = config.grid.features_per_level
    if f == "auto":
        return 4 if ndc else 2
    return int(f)


def grid_encoding_kind(config: FitConfig, ndc: bool) -> str:
    """``config.grid.encoding``, with ``"auto"`` resolved: TensoRF's vector-matrix factors (``"vm"``) in a box,
    the hash grids in NDC (forward-facing).

    Lego 200 px, 10 minutes beside another run: two VM scales 33.40 dB (6708 steps), one 33.33 (9811), the
    hash grids 32.83 (7078, the same machine speed); in NDC the VM factors are not measured."""
    e = config.grid.encoding
    if e == "auto":
        return "hash" if ndc else "vm"
    return str(e)


@dataclass(frozen=True)
class FitSettings:
    """What a fit derived from its data, every "auto" of its config resolved; saved with the run
    (``config.json``'s ``derived``, every checkpoint) as :meth:`to_dict`.

    Runs saved before a setting existed lack its key: :meth:`from_dict` leaves it ``None`` and
    :meth:`resolved` takes the value those runs used (the config's own), so old runs load as they were.
    """

    pos_bands: int
    view_dependent: bool
    coord_scale: float  # positions scaled into [-1, 1] for the MLP's encoding
    step_size: float  # marching step (world units; NDC: in t)
    pixel_footprint: float | None = None  # at the nearest object distance, in the field's coordinates
    num_samples: int | None = None
    num_importance: int | None = None
    occupancy_resolution: int | str | None = None  # str: an old run's config "auto" (refused)
    distortion_weight: float = 0.0
    sparsity_weight: float | None = None
    # grid runs: the finest resolution, features per level and the encoding ("hash" / "vm")
    grid_resolution: int | None = None
    grid_features: int | None = None
    grid_encoding: str | None = None
    scene_box: list | None = None  # (2, 3): the visual hull's box (scene_box "auto"), else the file's box
    ndc_aabb: list | None = None  # (2, 3): the NDC box of the training rays (grid runs on LLFF data)

    #: keys written only when set, in the order config.json has them
    _ORDER = ("pos_bands", "view_dependent", "coord_scale", "pixel_footprint", "step_size", "num_samples",
              "num_importance", "occupancy_resolution", "distortion_weight", "sparsity_weight")
    _WHEN_SET = ("grid_resolution", "grid_features", "grid_encoding", "scene_box", "ndc_aabb")

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self._ORDER}
        return d | {k: getattr(self, k) for k in self._WHEN_SET if getattr(self, k) is not None}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "FitSettings":
        """From :meth:`to_dict` output, or a ``derived`` of an earlier release (``ValueError`` naming
        unknown or missing keys)."""
        return settings_from_saved(cls, d)

    def resolved(self, config: FitConfig, unbounded: bool) -> "FitSettings":
        """Every ``None`` a run of an earlier release left, as that release took it from ``config``."""
        occupancy = self.occupancy_resolution
        if occupancy is None and config.occupancy.enabled:
            occupancy = config.occupancy.resolution  # "auto" here is refused when the grid is built
        sparsity = self.sparsity_weight
        if sparsity is None and config.field.kind == "grid":
            sparsity = config.grid.sparsity_weight  # "auto" here is refused when the term is computed
        grid = config.field.kind == "grid"
        return dataclasses.replace(
            self, num_samples=config.num_samples if self.num_samples is None else self.num_samples,
            num_importance=config.num_importance if self.num_importance is None else self.num_importance,
            occupancy_resolution=occupancy, sparsity_weight=sparsity,
            grid_features=(grid_features_per_level(config, unbounded) if grid and self.grid_features is None
                           else self.grid_features),
            grid_encoding=(grid_encoding_kind(config, unbounded) if grid and self.grid_encoding is None
                           else self.grid_encoding))


class NeRFModel(torch.nn.Module):
    """Field(s), occupancy grid and the per-scene ray settings of a supervised fit."""

    def __init__(self, config: FitConfig, settings: FitSettings, aabb: torch.Tensor | None, unbounded: bool):
        super().__init__()
        from anerf.models.fields.mlp_field import RadianceField

        f = config.field
        self.kind = f.kind
        if f.kind not in ("mlp", "grid"):
            raise ValueError(f"config field.kind must be 'mlp' or 'grid', got {f.kind!r}")
        if f.kind == "grid" and (aabb is None or not config.occupancy.enabled):
            raise ValueError("field.kind 'grid' needs a box (the scene box, or for LLFF / NDC data the NDC box of "
                             "its rays: derived 'ndc_aabb') and occupancy.enabled")
        settings = settings.resolved(config, unbounded)

        def make_field():
            if f.kind == "grid":
                from anerf.models.fields.grid_field import GridField

                g = config.grid
                encoding = settings.grid_encoding
                levels = g.vm_scales if encoding == "vm" else g.num_levels
                return GridField(aabb[0].tolist(), aabb[1].tolist(), num_levels=levels,
                                 features_per_level=settings.grid_features,
                                 log2_table_size=g.log2_table_size,
                                 base_resolution=min(g.base_resolution, settings.grid_resolution),
                                 finest_resolution=settings.grid_resolution, hidden_width=g.hidden_width,
                                 geo_feat_dim=g.geo_feat_dim, color_width=g.color_width, dir_bands=f.dir_bands,
                                 view_dependent=settings.view_dependent, density_activation=f.density_activation,
                                 decoder_precision=config.precision,
                                 start_levels=min(g.c2f_start_levels, levels) if g.c2f_steps > 0 else None,
                                 encoding=encoding, vm_components=g.vm_components,
                                 **({"init_scale": g.vm_init_scale} if encoding == "vm" else {}))
            return RadianceField(pos_bands=settings.pos_bands, dir_bands=f.dir_bands, width=f.width, depth=f.depth,
                                 skips=tuple(f.skips), color_width=f.color_width,
                                 view_dependent=settings.view_dependent, density_activation=f.density_activation,
                                 coord_scale=settings.coord_scale)

        self.field = make_field()
        self.fine_field = make_field() if (config.separate_fine_field and settings.num_importance > 0) else None
        self.occupancy = None
        if config.occupancy.enabled and aabb is not None:
            from anerf.models.rendering.occupancy import OccupancyGrid

            o = config.occupancy
            if settings.occupancy_resolution == "auto":
                raise ValueError("occupancy.resolution 'auto' is resolved from the data: the run's derived settings "
                                 "need 'occupancy_resolution'")
            self.occupancy = OccupancyGrid(aabb[0].tolist(), aabb[1].tolist(), resolution=int(settings.occupancy_resolution),
                                           ema_decay=o.ema_decay, threshold=o.threshold, warmup_steps=o.warmup_steps)
        self.settings = RenderSettings(num_samples=settings.num_samples, num_importance=settings.num_importance,
                                       perturb=config.perturb, occupancy=self.occupancy is not None,
                                       step_size=settings.step_size, unbounded=unbounded, packed=f.kind == "grid",
                                       train_stop_eps=config.grid.train_stop_eps if f.kind == "grid" else 0.0)
        # the sparsity term's weight as derived from the data
        self.sparsity_weight = settings.sparsity_weight
        # the grid field casts its decoder itself (grid lookups and compositing stay fp32)
        self.precision = config.precision if f.kind == "mlp" else "fp32"

    @classmethod
    def from_settings(cls, config: FitConfig, settings: FitSettings, scene) -> "NeRFModel":
        """The model of a run from its config and the settings derived from the data (``config.json``).

        ``scene``: what the model needs of the data, its ``aabb`` (``(2, 3)`` or ``None``) and
        ``unbounded`` (NDC rays), as a :class:`anerf.data.scene_data.SceneData` has them. Without a
        scene box, ``settings.ndc_aabb`` (the NDC box of the training rays, grid runs on LLFF data)
        holds the grids and the occupancy grid; the rays march in NDC as in a box."""
        aabb = scene.aabb
        if aabb is None and settings.ndc_aabb is not None:
            aabb = torch.tensor(settings.ndc_aabb, dtype=torch.float32)
        return cls(config, settings, aabb, unbounded=scene.unbounded)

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
        weight = g.sparsity_weight if self.sparsity_weight is None else self.sparsity_weight
        if weight == "auto":
            raise ValueError("grid.sparsity_weight 'auto' is resolved from the data: the run's derived settings "
                             "need 'sparsity_weight'")
        if weight > 0:
            occ = self.occupancy
            frac = occ.prior_fraction() if (g.sparsity_region == "prior" and occ is not None) else 1.0
            if frac < 1.0:
                # only where the field is ever evaluated, at the same density of points per volume and
                # weighted by that volume's share of the box: the same expected gradient there as points
                # drawn in the whole box, for a fraction of the evaluations (lego's hull: 8 % of its box)
                pts = occ.random_points_in_prior(max(1, round(g.sparsity_points * frac)), generator)
            else:
                lo, hi = self.field.encoding.aabb_min, self.field.encoding.aabb_max
                pts = lo + (hi - lo) * torch.rand(g.sparsity_points, 3, generator=generator).to(lo.device)
            # opacity of one marching step: pushes empty space to exactly empty, saturates on surfaces; sparse
            # table gradients (the render's dense ones absorb them; densify_sparse_gradients covers the rest)
            opacity = -torch.expm1(-self.field.density(pts, sparse_grad=True) * self.settings.step_size)
            terms.append(weight * frac * opacity.mean())
        return sum(terms) if terms else None

    def densify_sparse_gradients(self) -> None:
        """Make every sparse ``.grad`` dense (a sparse lookup's gradient that no dense one was added to), before
        an optimizer or an all-reduce that takes dense gradients only."""
        for p in self.parameters():
            if p.grad is not None and p.grad.is_sparse:
                p.grad = p.grad.to_dense()

    def render(self, origins, directions, near, far, background, generator=None, training=True, chunk=None):
        """Render rays ``(R, 3)`` / ``(R,)`` bounds, moved to the model's device (no-op when there)."""
        dev = next(self.parameters()).device
        origins, directions, near, far = (t.to(dev) for t in (origins, directions, near, far))
        if background is not None:
            background = background.to(dev)
        ctx = (torch.autocast(dev.type, dtype=torch.bfloat16) if self.precision == "bf16"
               else contextlib.nullcontext())
        renderer, rays = self.renderer(training), RayBundle(origins, directions, near=near, far=far)
        kw = dict(background=background, generator=generator, training=training,
                  fine_rgb_sigma_fn=None if self.fine_field is None else conditional_field(self.fine_field))
        with ctx:
            if chunk is None:
                return renderer.render(rays, conditional_field(self.field), **kw)
            return renderer.render_chunked(rays, conditional_field(self.field), chunk, **kw)

    def renderer(self, training: bool = True) -> VolumeRenderer:
        """The volume renderer of the fit: occupancy marching through the grid (packed samples for a
        grid field) where the scene has a box, else stratified samples plus the hierarchical pass;
        samples jittered only while training (``perturb``)."""
        s = self.settings
        perturb = s.perturb and training
        stop = dict(early_stop_eps=s.early_stop_eps, segment=s.segment, train_stop_eps=s.train_stop_eps)
        if self.occupancy is not None:
            marcher = PackedOccupancySampler if s.packed else OccupancySampler
            return VolumeRenderer(marcher(self.occupancy, s.step_size, perturb), **stop)
        bounds = dict(unbounded=s.unbounded, last_delta=s.last_delta)
        importance = PDFSampler(s.num_importance, perturb, **bounds) if s.num_importance > 0 else None
        return VolumeRenderer(StratifiedSampler(s.num_samples, perturb, **bounds), importance, **stop)


def compile_fields(model: NeRFModel) -> None:
    """``torch.compile`` the model's fields in place (``nn.Module.compile``: parameters and
    ``state_dict`` keys unchanged, so checkpoints load with or without it). Sample counts vary per
    batch under occupancy marching, hence dynamic shapes."""
    for f in (model.field, model.fine_field):
        if f is not None:
            f.compile(dynamic=True)
