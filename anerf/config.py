"""Dataclass configs with named presets, saved next to every run so it can be reproduced.

``"auto"`` values are derived from the data when a run starts (see :mod:`anerf.train.fit`):
PE bands from the pixel footprint, view dependence from the dataset's multiview colour
consistency, background from the images' alpha, marching step from the pixel footprint.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass
from dataclasses import field as dc_field
from typing import Any

__all__ = ["FieldConfig", "OccupancyConfig", "FitConfig", "FIT_PRESETS", "fit_preset", "config_from_dict"]


@dataclass
class FieldConfig:
    """Radiance-field MLP (see :class:`anerf.models.field.RadianceField`)."""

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
    resolution: int = 64
    update_every: int = 16
    warmup_steps: int = 256
    threshold: float = 0.01  # on sigma * step (opacity of one step), as nerfacc
    ema_decay: float = 0.95
    step_ratio: float = 0.5  # marching step = step_ratio * pixel footprint


@dataclass
class FitConfig:
    """Supervised NeRF fitting (``anerf fit``)."""

    preset: str = "vanilla"
    field: FieldConfig = dc_field(default_factory=FieldConfig)
    separate_fine_field: bool = True
    num_samples: int = 64
    num_importance: int = 128
    occupancy: OccupancyConfig = dc_field(default_factory=OccupancyConfig)
    rays_per_batch: int = 1024
    lr: float = 5e-4
    lr_decay_steps: int = 250_000  # lr * 0.1 ** (step / lr_decay_steps), as nerf-pytorch
    iters: int = 200_000
    minutes: float | None = None  # wall-clock training budget (overrides iters when reached first)
    precision: str = "fp32"  # or "bf16" (autocast of the field; compositing stays fp32)
    background: str = "auto"  # auto: white when images have alpha, else none; white/black/random
    downscale: float = 1.0
    eval_every: int = 2500
    eval_at_seconds: tuple[float, ...] = ()  # also evaluate when the training time passes each of these
    eval_views: int = 8
    log_every: int = 100
    checkpoint_every: int = 2500
    render_chunk: int = 4096
    final_renders: bool = True  # test-view renders and an orbit GIF when training ends
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _fast() -> FitConfig:
    # CPU-friendly: a small field, auto bands, occupancy skipping, no fine pass.
    return FitConfig(
        preset="fast",
        field=FieldConfig(pos_bands="auto", dir_bands=2, width=64, depth=3, skips=(), color_width=32,
                          view_dependent="auto", density_activation="trunc_exp"),
        separate_fine_field=False, num_samples=48, num_importance=0,
        occupancy=OccupancyConfig(enabled=True, resolution=32, update_every=16, warmup_steps=128),
        rays_per_batch=1024, lr=5e-3, lr_decay_steps=20_000, iters=20_000, eval_every=500, eval_views=8,
        log_every=50, checkpoint_every=500, render_chunk=8192,
    )


def _vanilla() -> FitConfig:
    # NeRF paper / nerf-pytorch defaults: 8 x 256, L = 10 / 4, 64 + 128 samples, 1024 rays, lr 5e-4.
    return FitConfig(preset="vanilla")


FIT_PRESETS = {"fast": _fast, "vanilla": _vanilla}


def fit_preset(name: str) -> FitConfig:
    if name not in FIT_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(FIT_PRESETS)}")
    return FIT_PRESETS[name]()


def config_from_dict(d: dict[str, Any]) -> FitConfig:
    """Rebuild a :class:`FitConfig` from :meth:`FitConfig.to_dict` output (``config.json``)."""
    d = dict(d)
    fld = FieldConfig(**{**d.pop("field", {})})
    fld.skips = tuple(fld.skips)
    occ = OccupancyConfig(**d.pop("occupancy", {}))
    if "eval_at_seconds" in d:
        d["eval_at_seconds"] = tuple(d["eval_at_seconds"])
    known = {f.name for f in dataclasses.fields(FitConfig)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"config has unknown keys: {sorted(unknown)}")
    return FitConfig(field=fld, occupancy=occ, **d)
