"""Volume rendering: alpha compositing of densities and colours along rays.

For samples ``t_i`` with interval lengths ``delta_i`` (in t-space, i.e. distance along a unit
direction) and densities ``sigma_i``::

    alpha_i = 1 - exp(-sigma_i delta_i)                = -expm1(-sigma_i delta_i)
    T_i     = prod_{j<i} (1 - alpha_j)                 = exp(-sum_{j<i} sigma_j delta_j)
    w_i     = T_i alpha_i
    rgb     = sum_i w_i c_i + (1 - opacity) background,   opacity = sum_i w_i

Numerics (docs/architecture.md, "Numerics"; tested in ``tests/models/test_renderer.py``):

* ``-expm1`` keeps ``alpha`` accurate for tiny ``sigma delta`` (``1 - exp`` would round to 0).
* ``T`` is ``exp`` of an **exclusive** cumulative sum, built by shifting the inclusive sum --
  never ``cumsum - x``, which loses digits and gives ``inf - inf`` once the optical depth
  overflows. Every factor (``T``, ``exp(-sigma delta)``) lies in ``[0, 1]``, so values and
  gradients stay finite for ``sigma = 0``, ``sigma -> 1e10``, ``delta = 1e-30`` and ``1e10``.
* Accumulation is float32 at least: bf16 / fp16 inputs are cast up inside, with autocast
  disabled, and the outputs are float32 (float64 inputs stay float64).
"""

from __future__ import annotations

import torch

__all__ = ["composite", "deltas_from_t"]

# Opacity at or below this counts as "nothing hit": depths are 0 there (a weighted mean of
# t over a vanishing total weight would be all rounding noise).
OPACITY_EPS = 1e-10


def deltas_from_t(t: torch.Tensor, far: torch.Tensor | None = None, last: float = 1e10) -> torch.Tensor:
    """Interval lengths ``delta_i = t_{i+1} - t_i``; the last one runs to ``far`` or is ``last``.

    The default ``last = 1e10`` (nerf-pytorch's) makes the last sample opaque wherever its
    density is positive, i.e. a wall at the end of the ray; pass ``far`` to stop the ray there
    (``far - t_{S-1}``, clamped at 0). For samples that stand for bins (e.g. the midpoints of
    :func:`~anerf.models.rendering.sampling.stratified_samples`) the bin widths
    ``sample_edges(t, near, far).diff(dim=-1)`` are the better deltas.

    Args:
        t: ``(R, S)`` sorted sample positions.
        far: ``(R,)`` ray ends, or ``None``.
        last: length of the last interval when ``far`` is ``None``.

    Returns:
        ``deltas (R, S)``, same dtype as ``t``.
    """
    inner = t[..., 1:] - t[..., :-1]
    if far is None:
        tail = torch.full_like(t[..., :1], last)
    else:
        far = torch.as_tensor(far, dtype=t.dtype, device=t.device).expand(t.shape[:-1])
        tail = (far[..., None] - t[..., -1:]).clamp_min(0.0)
    return torch.cat([inner, tail], dim=-1)


def composite(
    sigma: torch.Tensor,
    rgb: torch.Tensor,
    t: torch.Tensor,
    deltas: torch.Tensor,
    background: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Alpha-composite samples along rays.

    Args:
        sigma: ``(R, S)`` densities (negative values count as 0; ``inf`` is an opaque sample, finite
            results even over a zero-length interval).
        rgb: ``(R, S, 3)`` colours.
        t: ``(R, S)`` sorted sample positions (for the depths).
        deltas: ``(R, S)`` interval lengths (:func:`deltas_from_t`).
        background: ``(3,)`` or ``(R, 3)`` colour composited behind the samples, or ``None``
            (no background: ``rgb`` is premultiplied by ``opacity``). A learned background is a
            parameter the caller owns; its gradient flows.
        mask: ``(R, S)`` bool, ``True`` for samples that were **not** evaluated (empty space
            skipped): their ``sigma`` counts as 0 and their ``rgb`` is ignored, so whatever those
            entries hold (even NaN) cannot leak into values or gradients.

    Returns:
        A dict of float32 (float64 for float64 inputs) tensors:

        * ``"rgb"`` ``(R, 3)``: ``sum_i w_i c_i`` (+ ``(1 - opacity) background``).
        * ``"depth"`` ``(R,)``: expected t, ``sum_i w_i t_i / opacity``; 0 where opacity is ~0
          (``<= 1e-10``: there the ratio is noise and its gradient would blow up as 1 / opacity).
        * ``"depth_sum"`` ``(R,)``: the unnormalised ``sum_i w_i t_i`` (depth over a black
          background, for losses that should fade with opacity).
        * ``"depth_median"`` ``(R,)``: the first ``t_i`` at which the cumulative weight reaches
          half of the ray's **total weight** (``0.5 * opacity``, not 0.5), i.e. the median of the
          same normalised distribution ``"depth"`` is the mean of -- defined for semi-transparent
          rays too; 0 where opacity is ~0 (as ``"depth"``). Differentiable in ``t`` only (the
          index is discrete).
        * ``"opacity"`` ``(R,)``: ``sum_i w_i`` (accumulated alpha).
        * ``"weights"`` ``(R, S)``: ``w_i = T_i alpha_i``.
        * ``"transmittance"`` ``(R, S)``: ``T_i``, the light reaching sample ``i`` (exclusive).
    """
    if sigma.shape != t.shape or deltas.shape != t.shape:
        shapes = f"sigma {tuple(sigma.shape)}, t {tuple(t.shape)}, deltas {tuple(deltas.shape)}"
        raise ValueError(f"{shapes} must match")
    if rgb.shape != (*sigma.shape, 3):
        raise ValueError(f"rgb must be {(*sigma.shape, 3)}, got {tuple(rgb.shape)}")
    dtype = torch.promote_types(torch.promote_types(sigma.dtype, rgb.dtype), torch.float32)
    dtype = torch.promote_types(dtype, torch.promote_types(t.dtype, deltas.dtype))

    # Autocast would run cumsum / exp in bf16 or fp16 again; the whole composite is cheap
    # (elementwise + scans), so it runs at full precision.
    with torch.autocast(device_type=sigma.device.type, enabled=False):
        sigma = sigma.to(dtype)
        rgb = rgb.to(dtype)
        t = t.to(dtype)
        deltas = deltas.to(dtype)
        if mask is not None:
            # where (not multiplication) so NaN / inf in skipped entries stays out, gradients too.
            sigma = torch.where(mask, torch.zeros_like(sigma), sigma)
            rgb = torch.where(mask[..., None], torch.zeros_like(rgb), rgb)

        # Negative densities are not physical (alpha < 0, weights without bound): they count as 0.
        # A zero-length interval holds nothing even at sigma = inf (trunc_exp overflows above ~88,
        # and the last interval may be 0): where, not a product, so inf * 0 never makes a NaN.
        sigma = sigma.clamp_min(0.0)
        optical_depth = torch.where(deltas > 0, sigma, torch.zeros_like(sigma)) * deltas  # sigma_i delta_i >= 0
        alpha = -torch.expm1(-optical_depth)
        inclusive = torch.cumsum(optical_depth, dim=-1)
        exclusive = torch.cat([torch.zeros_like(inclusive[..., :1]), inclusive[..., :-1]], dim=-1)
        transmittance = torch.exp(-exclusive)
        weights = transmittance * alpha

        opacity = weights.sum(dim=-1)
        color = (weights[..., None] * rgb).sum(dim=-2)
        if background is not None:
            background = torch.as_tensor(background, device=color.device).to(dtype)
            color = color + (1.0 - opacity)[..., None] * background

        depth_sum = (weights * t).sum(dim=-1)
        hit = opacity > OPACITY_EPS
        depth = torch.where(hit, depth_sum / opacity.clamp_min(OPACITY_EPS), torch.zeros_like(depth_sum))

        # Cumulative weights are non-decreasing (sums of non-negatives), as searchsorted needs;
        # half of the last entry is always reached, so the index stays < S.
        cum_weights = torch.cumsum(weights.detach(), dim=-1)
        half = 0.5 * cum_weights[..., -1:]
        index = torch.searchsorted(cum_weights.contiguous(), half.contiguous(), side="left")
        index = index.clamp_max(t.shape[-1] - 1)
        median = torch.gather(t, -1, index)[..., 0]
        depth_median = torch.where(hit, median, torch.zeros_like(median))

    return {
        "rgb": color,
        "depth": depth,
        "depth_sum": depth_sum,
        "depth_median": depth_median,
        "opacity": opacity,
        "weights": weights,
        "transmittance": transmittance,
    }
