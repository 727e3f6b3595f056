"""The model of a supervised fit: field(s), occupancy grid and the per-scene ray settings.

:class:`NeRFModel` is built from a :class:`~anerf.config.FitConfig` and the values a fit derived
from its data (``config.json``'s ``derived``; see :mod:`anerf.train.fit`); it renders rays through
:class:`anerf.models.rendering.volume_renderer.VolumeRenderer` (composed by :meth:`NeRFModel.renderer`).
"""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING, Any

import torch

from anerf.models.rendering.volume_renderer import RenderSettings, VolumeRenderer, conditional_field
from anerf.models.rendering.samplers import OccupancySampler, PackedOccupancySampler, PDFSampler, Rays, StratifiedSampler

if TYPE_CHECKING:
    from anerf.config import FitConfig

__all__ = ["NeRFModel", "compile_fields", "grid_encoding_kind", "grid_features_per_level"]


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


class NeRFModel(torch.nn.Module):
    """Field(s), occupancy grid and the per-scene ray settings of a supervised fit."""

    def __init__(self, config: FitConfig, pos_bands: int, view_dependent: bool, coord_scale: float,
                 aabb: torch.Tensor | None, step_size: float, unbounded: bool,
                 num_samples: int | None = None, num_importance: int | None = None,
                 grid_resolution: int | None = None, occupancy_resolution: int | None = None,
                 grid_features: int | None = None, sparsity_weight: float | None = None,
                 grid_encoding: str | None = None):
        super().__init__()
        from anerf.models.fields.mlp_field import RadianceField

        f = config.field
        self.kind = f.kind
        if f.kind not in ("mlp", "grid"):
            raise ValueError(f"config field.kind must be 'mlp' or 'grid', got {f.kind!r}")
        if f.kind == "grid" and (aabb is None or not config.occupancy.enabled):
            raise ValueError("field.kind 'grid' needs a box (the scene box, or for LLFF / NDC data the NDC box of "
                             "its rays: derived 'ndc_aabb') and occupancy.enabled")

        def make_field():
            if f.kind == "grid":
                from anerf.models.fields.grid_field import GridField

                g = config.grid
                encoding = grid_encoding or grid_encoding_kind(config, unbounded)
                levels = g.vm_scales if encoding == "vm" else g.num_levels
                return GridField(aabb[0].tolist(), aabb[1].tolist(), num_levels=levels,
                                 features_per_level=grid_features or grid_features_per_level(config, unbounded),
                                 log2_table_size=g.log2_table_size,
                                 base_resolution=min(g.base_resolution, grid_resolution),
                                 finest_resolution=grid_resolution, hidden_width=g.hidden_width,
                                 geo_feat_dim=g.geo_feat_dim, color_width=g.color_width, dir_bands=f.dir_bands,
                                 view_dependent=view_dependent, density_activation=f.density_activation,
                                 decoder_precision=config.precision,
                                 start_levels=min(g.c2f_start_levels, levels) if g.c2f_steps > 0 else None,
                                 encoding=encoding, vm_components=g.vm_components,
                                 **({"init_scale": g.vm_init_scale} if encoding == "vm" else {}))
            return RadianceField(pos_bands=pos_bands, dir_bands=f.dir_bands, width=f.width, depth=f.depth,
                                 skips=tuple(f.skips), color_width=f.color_width, view_dependent=view_dependent,
                                 density_activation=f.density_activation, coord_scale=coord_scale)

        self.field = make_field()
        num_samples = config.num_samples if num_samples is None else num_samples
        num_importance = config.num_importance if num_importance is None else num_importance
        self.fine_field = make_field() if (config.separate_fine_field and num_importance > 0) else None
        self.occupancy = None
        if config.occupancy.enabled and aabb is not None:
            from anerf.models.rendering.occupancy import OccupancyGrid

            o = config.occupancy
            resolution = o.resolution if occupancy_resolution is None else occupancy_resolution
            if resolution == "auto":
                raise ValueError("occupancy.resolution 'auto' is resolved from the data: pass occupancy_resolution "
                                 "(derive_settings' 'occupancy_resolution')")
            self.occupancy = OccupancyGrid(aabb[0].tolist(), aabb[1].tolist(), resolution=int(resolution),
                                           ema_decay=o.ema_decay, threshold=o.threshold, warmup_steps=o.warmup_steps)
        self.settings = RenderSettings(num_samples=num_samples, num_importance=num_importance,
                                       perturb=config.perturb, occupancy=self.occupancy is not None, step_size=step_size, unbounded=unbounded,
                                       packed=f.kind == "grid",
                                       train_stop_eps=config.grid.train_stop_eps if f.kind == "grid" else 0.0)
        # the sparsity term's weight as derived from the data (None: config.grid.sparsity_weight, a number)
        self.sparsity_weight = sparsity_weight
        # the grid field casts its decoder itself (grid lookups and compositing stay fp32)
        self.precision = config.precision if f.kind == "mlp" else "fp32"

    @classmethod
    def from_derived(cls, config: FitConfig, derived: dict[str, Any], scene) -> "NeRFModel":
        """The model of a run from its config and the values derived from the data (``config.json``).

        ``scene``: what the model needs of the data, its ``aabb`` (``(2, 3)`` or ``None``) and
        ``unbounded`` (NDC rays), as a :class:`anerf.data.scene_data.SceneData` has them. Without a
        scene box, ``derived["ndc_aabb"]`` (the NDC box of the training rays, grid runs on LLFF data)
        holds the grids and the occupancy grid; the rays march in NDC as in a box."""
        aabb = scene.aabb
        if aabb is None and derived.get("ndc_aabb") is not None:
            aabb = torch.tensor(derived["ndc_aabb"], dtype=torch.float32)
        return cls(config, derived["pos_bands"], derived["view_dependent"], derived["coord_scale"], aabb,
                   derived["step_size"], unbounded=scene.unbounded, num_samples=derived.get("num_samples"),
                   num_importance=derived.get("num_importance"), grid_resolution=derived.get("grid_resolution"),
                   occupancy_resolution=derived.get("occupancy_resolution"), grid_features=derived.get("grid_features"),
                   sparsity_weight=derived.get("sparsity_weight"), grid_encoding=derived.get("grid_encoding"))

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
            raise ValueError("grid.sparsity_weight 'auto' is resolved from the data: pass sparsity_weight "
                             "(derive_settings' 'sparsity_weight')")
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
        renderer, rays = self.renderer(training), Rays(origins, directions, near, far)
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
