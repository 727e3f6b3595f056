"""Schedules of adversarial training: what changes with the step or the run's progress.

``progress`` is the run's fraction of its planned images (:func:`planned_images`: ``iters x batch``, or
the time budget times the measured rate), so a schedule given as a fraction of the run stretches with
the budget; the ``*_steps`` forms count iterations instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from torch import nn

from anerf.config import GanConfig

__all__ = ["PLAN_WARMUP_STEPS", "Schedules", "schedules_at", "patch_scale_bounds", "pe_progress_at", "set_pe_progress",
           "density_noise_at", "blur_sigma_at", "opacity_prior_at", "local_weight_at", "ema_decay_at",
           "planned_images"]

def patch_scale_bounds(config: GanConfig, step: int) -> tuple[float, float]:
    """``(s_min, s_max)`` of the patch scale at ``step``: GRAF's ``s_min = max_scale * exp(-k * anneal)``
    with ``k = 3 step / 1000`` (GRAF steps ``k`` every 1000 iterations; continuous here, the same curve),
    floored at ``min_scale``."""
    k = 3.0 * step / 1000.0
    s_min = max(config.min_scale, config.max_scale * math.exp(-k * config.scale_anneal))
    return min(s_min, config.max_scale), config.max_scale


def pe_progress_at(config: GanConfig, step: int, progress: float | None = None) -> float:
    """Coarse-to-fine progress of the positional encoding (1: every band); ``progress`` is the run's
    fraction of planned images (used when ``pe_warmup_fraction`` is set)."""
    if config.pe_warmup_fraction is not None:
        f = config.pe_warmup_fraction
        return 1.0 if f <= 0 else min(1.0, (progress or 0.0) / f)
    return 1.0 if config.pe_warmup_steps <= 0 else min(1.0, step / config.pe_warmup_steps)


def set_pe_progress(G: nn.Module, progress: float, run_progress: float | None = None) -> None:
    """Schedules inside the generator: the field's encoding window, and ``G.set_progress`` (e.g. the
    tri-planes' blob fade) with the run's fraction of planned images."""
    field = getattr(G, "field", None)
    if field is not None and hasattr(field, "set_progress"):
        field.set_progress(progress)
    if run_progress is not None and hasattr(G, "set_progress"):
        G.set_progress(run_progress)


def density_noise_at(config: GanConfig, step: int, progress: float | None = None) -> float:
    """Density noise std, decaying linearly to 0 over ``density_noise_steps`` (or ``density_noise_fraction``
    of the planned images)."""
    if config.density_noise <= 0:
        return 0.0
    if config.density_noise_fraction is not None:
        f = config.density_noise_fraction
        return 0.0 if f <= 0 else config.density_noise * max(0.0, 1.0 - (progress or 0.0) / f)
    if config.density_noise_steps <= 0:
        return 0.0
    return config.density_noise * max(0.0, 1.0 - step / config.density_noise_steps)


def blur_sigma_at(config: GanConfig, progress: float) -> float:
    """Blur of D's inputs (px): ``blur_sigma`` faded linearly to 0 over ``blur_fraction`` of the run (EG3D)."""
    if config.blur_sigma <= 0 or config.blur_fraction <= 0:
        return 0.0
    return config.blur_sigma * max(0.0, 1.0 - progress / config.blur_fraction)


def opacity_prior_at(config: GanConfig, progress: float) -> float:
    """Weight of the opacity prior, ramped in linearly over ``opacity_prior_fraction`` of the run."""
    if config.opacity_prior <= 0:
        return 0.0
    f = config.opacity_prior_fraction
    return config.opacity_prior * (1.0 if f <= 0 else min(1.0, progress / f))


def local_weight_at(config: GanConfig, progress: float) -> float:
    """Weight of the local D's term in G's loss: 0 without a local D or before ``disc_local_start``, then
    ramped in linearly over ``disc_local_ramp`` of the run to ``disc_local_weight``."""
    if config.disc_local_scale <= 0 or progress < config.disc_local_start:
        return 0.0
    ramp = config.disc_local_ramp
    return config.disc_local_weight * (1.0 if ramp <= 0 else min(1.0, (progress - config.disc_local_start) / ramp))


def ema_decay_at(config: GanConfig, images_seen: int) -> float:
    """Per-step EMA decay. With ``ema_kimg`` (EG3D / StyleGAN2): a half-life of ``min(ema_kimg * 1000,
    ema_rampup * images_seen)`` images, so a short run averages over its recent past instead of
    keeping its random start, and a long run reaches the full half-life; else ``ema_decay``."""
    if config.ema_kimg is None:
        return config.ema_decay
    half_life = config.ema_kimg * 1000.0
    if config.ema_rampup is not None and config.ema_rampup > 0:
        half_life = min(half_life, images_seen * config.ema_rampup)
    return 0.5 ** (config.batch_size / max(half_life, 1e-8))


#: steps timed before a time-budgeted run fixes its planned length (images the budget will see)
PLAN_WARMUP_STEPS = 10


def planned_images(config: GanConfig, seconds_per_step: float | None = None) -> int | None:
    """Images the run will see: ``iters x batch`` when the iteration count bounds it, else the time
    budget times the measured rate (``None`` until measured). Schedules are fractions of this."""
    by_iters = config.iters * config.batch_size if config.iters is not None else None
    if config.minutes is None:
        return by_iters
    if seconds_per_step is None:
        return None
    by_time = int(config.minutes * 60.0 / max(seconds_per_step, 1e-9) * config.batch_size)
    return by_time if by_iters is None else min(by_iters, by_time)


@dataclass(frozen=True)
class Schedules:
    """The scheduled values of one step."""

    progress: float  # fraction of the planned images seen before this step (0 until planned)
    s_min: float  # patch scale bounds
    s_max: float
    density_noise: float
    blur_sigma: float
    opacity_prior: float  # weight of the opacity prior
    local_weight: float = 0.0  # weight of the local D's term in G's loss


def schedules_at(config: GanConfig, step: int, planned: int | None) -> Schedules:
    """Every schedule at ``step`` of a run that plans ``planned`` images (``None``: not yet known)."""
    progress = min(1.0, step * config.batch_size / planned) if planned else 0.0
    s_min, s_max = patch_scale_bounds(config, step)
    return Schedules(progress, s_min, s_max, density_noise_at(config, step, progress), blur_sigma_at(config, progress),
                     opacity_prior_at(config, progress), local_weight_at(config, progress))
