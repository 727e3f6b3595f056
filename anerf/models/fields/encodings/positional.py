"""NeRF positional encoding, coarse-to-fine band annealing, and the rules that pick its bands.

``gamma(p) = (p, sin(2^0 pi p), cos(2^0 pi p), ..., sin(2^(L-1) pi p), cos(2^(L-1) pi p))``
applied to every coordinate of ``p``. Layout of the last axis (``D = in_dim``)::

    [ p (D) | sin(2^0 pi p) (D), cos(2^0 pi p) (D) | ... | sin(2^(L-1) pi p) (D), cos(...) (D) ]

so ``out_dim = D * (include_input + 2 L)``, the band-major order of the NeRF paper.

Choosing ``L`` (see :func:`auto_num_bands`, :func:`anerf.geometry.pixel_footprint`)
    Band ``k`` has period ``2 / 2^k`` in encoding coordinates. Images whose pixels cover a
    footprint ``f`` (in the same units) at the nearest surface can only resolve periods
    ``>= 2 f`` (Nyquist), so higher bands only let the field fit aliasing / noise:
    ``L = floor(log2(1 / f)) + 1``. Example: 64 px across a 50 deg field of view
    (``fx = 32 / tan 25deg = 68.6`` px), camera 2.5 from the centre of a unit sphere: nearest
    depth 1.5, ``f = 1.5 / 68.6 = 0.0219``, ``log2(1 / f) = 5.52``, so ``L = 6`` (band 5:
    period 0.0625 >= 0.0437; band 6: 0.03125 < 0.0437).

Precision (see :func:`max_safe_bands`)
    In float32, ``2^k pi x`` is rounded to the float32 grid (half an ulp, ``6e-8`` relative) and
    ``pi`` itself is off by ``2.8e-8`` relative, so the argument of band ``k`` is wrong by up to
    about ``2^k pi |x| * 9e-8``: the error doubles with every band (8.4e-4 at band 12, ``|x| <= 1``).
    Measured (sin and cos, ``|x| <= r``, abs error <= 1e-3): 13 safe bands for ``r = 1``, 12 for
    ``r = 2``, 11 for ``r = 4`` (each doubling of the range costs exactly one band). This is
    inherent to float32 *coordinates*, not to the formula: a point is only known to half an ulp,
    which moves band ``k`` by as much, so exact argument reduction would not buy real accuracy.
    :class:`PositionalEncoding` warns with a :class:`PrecisionWarning` when ``num_bands`` exceeds
    the unit-range figure (13); it warns rather than raises because smaller coordinate ranges or
    float64 make more bands usable.

Annealing (BARF, Lin et al. 2021)
    :meth:`PositionalEncoding.set_progress` weights band ``k`` by
    ``(1 - cos(pi * clamp(alpha - k, 0, 1))) / 2`` with ``alpha = progress * L``: at progress 0
    only the identity part is non-zero, at progress 1 every band has weight 1.
"""

from __future__ import annotations

import functools
import math
import warnings

import torch
from torch import Tensor, nn

__all__ = [
    "PositionalEncoding",
    "PrecisionWarning",
    "auto_num_bands",
    "max_safe_bands",
]

# Bands searched by max_safe_bands: 2^31 pi |x| is far past any float32 precision anyway.
_SEARCH_BANDS = 32
# Grid of max_safe_bands on [-1, 1], scaled by the range; odd, so most points are not dyadic.
_GRID_POINTS = 100_001


class PrecisionWarning(UserWarning):
    """A positional encoding asks for more bands than its dtype evaluates accurately."""


def _frequencies(num_bands: int, dtype: torch.dtype, device: torch.device | None = None) -> Tensor:
    """``(L,)`` angular frequencies ``2^k pi`` in ``dtype``.

    Powers of two are exact, so this equals the correctly rounded ``2^k pi`` in any float dtype;
    built per call (``L`` elements) so float64 inputs get float64 frequencies whatever
    ``Module.to`` did to buffers.
    """
    return torch.exp2(torch.arange(num_bands, dtype=dtype, device=device)) * math.pi


class PositionalEncoding(nn.Module):
    """NeRF positional encoding ``gamma`` with optional coarse-to-fine (BARF) annealing.

    Args:
        in_dim: ``D``, size of the last axis of the input (3 for points and directions).
        num_bands: ``L`` frequency bands ``2^k pi``, ``k = 0 .. L - 1`` (0 allowed: identity).
        include_input: prepend ``p`` itself.

    Attributes:
        out_dim: ``D * (include_input + 2 L)``.
        progress: current annealing progress in ``[0, 1]`` (1.0, all bands, by default). A plain
            attribute, not saved in ``state_dict``: trainers set it from the step every step.

    Warns:
        PrecisionWarning: when ``num_bands > max_safe_bands(1.0, torch.float32)`` (13).
    """

    def __init__(self, in_dim: int, num_bands: int, include_input: bool = True) -> None:
        super().__init__()
        if in_dim < 1:
            raise ValueError(f"in_dim must be >= 1, got {in_dim}")
        if num_bands < 0:
            raise ValueError(f"num_bands must be >= 0, got {num_bands}")
        if num_bands == 0 and not include_input:
            raise ValueError("num_bands=0 with include_input=False encodes nothing")
        self.in_dim = int(in_dim)
        self.num_bands = int(num_bands)
        self.include_input = bool(include_input)
        self.out_dim = self.in_dim * (int(self.include_input) + 2 * self.num_bands)
        self.progress = 1.0
        safe = max_safe_bands(1.0, torch.float32)
        if self.num_bands > safe:
            warnings.warn(
                f"PositionalEncoding: num_bands={self.num_bands} exceeds the {safe} bands that float32 "
                f"evaluates to 1e-3 for coordinates in [-1, 1] (the error doubles with each further band). "
                "Use fewer bands, smaller coordinates or float64 (see anerf.models.fields.encodings.positional.max_safe_bands).",
                PrecisionWarning, stacklevel=2,
            )

    def extra_repr(self) -> str:
        return f"in_dim={self.in_dim}, num_bands={self.num_bands}, include_input={self.include_input}"

    def set_progress(self, progress: float) -> None:
        """Set the coarse-to-fine progress (clamped to ``[0, 1]``); 1.0 uses every band fully."""
        progress = float(progress)
        if math.isnan(progress):
            raise ValueError("progress is NaN")
        self.progress = min(max(progress, 0.0), 1.0)

    def band_weights(self, dtype: torch.dtype = torch.float32, device: torch.device | None = None) -> Tensor:
        """``(L,)`` BARF window ``(1 - cos(pi * clamp(progress * L - k, 0, 1))) / 2``."""
        k = torch.arange(self.num_bands, dtype=dtype, device=device)
        t = (self.progress * self.num_bands - k).clamp(0.0, 1.0)
        return (1.0 - torch.cos(math.pi * t)) / 2.0

    def forward(self, x: Tensor) -> Tensor:
        """Encode ``x (..., D)`` -> ``(..., out_dim)`` (layout in the module docstring)."""
        if x.shape[-1] != self.in_dim:
            raise ValueError(f"PositionalEncoding expects (..., {self.in_dim}) inputs, got {tuple(x.shape)}")
        parts = [x] if self.include_input else []
        if self.num_bands:
            # One broadcasted multiply (..., 1, D) * (L, 1) -> (..., L, D), then sin and cos
            # (cos evaluated directly: sin(s + pi/2) would add a rounding of s at high bands).
            scaled = x[..., None, :] * _frequencies(self.num_bands, x.dtype, x.device)[:, None]
            enc = torch.stack((torch.sin(scaled), torch.cos(scaled)), dim=-2)  # (..., L, 2, D)
            if self.progress < 1.0:
                enc = enc * self.band_weights(x.dtype, x.device)[:, None, None]
            parts.append(enc.flatten(-3))
        return torch.cat(parts, dim=-1) if len(parts) > 1 else parts[0]


def auto_num_bands(pixel_footprint: float, max_bands: int = 16) -> int:
    """Number of bands the images can resolve: Nyquist on the pixel footprint.

    Band ``k`` (``sin(2^k pi p)``) has period ``2 / 2^k`` encoding units; it is kept when that
    period spans at least two pixel footprints, ``2 / 2^k >= 2 f``, i.e. ``k <= log2(1 / f)``.
    Bands ``0 .. floor(log2(1 / f))`` are kept, so ``L = floor(log2(1 / f)) + 1``, clamped to
    ``[0, max_bands]`` (0 when even band 0, period 2, is finer than two pixels).

    Args:
        pixel_footprint: ``f > 0``, the size of one pixel at the nearest surface in encoding
            coordinates (:func:`anerf.geometry.pixel_footprint`).
        max_bands: upper limit on the result.

    Returns:
        ``L``, for ``PositionalEncoding(num_bands=L)``. Example in the module docstring (``L = 6``).
    """
    f = float(pixel_footprint)
    if not (f > 0.0 and math.isfinite(f)):
        raise ValueError(f"pixel_footprint must be positive and finite, got {pixel_footprint}")
    if max_bands < 0:
        raise ValueError(f"max_bands must be >= 0, got {max_bands}")
    # The tiny slack keeps an exact power of two (period == 2 footprints) on the kept side.
    highest = math.floor(math.log2(1.0 / f) + 1e-9)
    return int(min(max(highest + 1, 0), max_bands))


@functools.lru_cache(maxsize=64)
def _max_safe_bands(coord_range: float, dtype: torch.dtype, tol: float) -> int:
    # The grid for range r is r * u with u fixed, so doubling r reproduces band k+1's products
    # exactly: the result drops by exactly one band per doubling.
    u = torch.linspace(-1.0, 1.0, _GRID_POINTS, dtype=torch.float64)
    x = (u * coord_range).to(dtype)
    x_ref = x.to(torch.float64)  # the same points: only the evaluation's own error is measured
    freqs = _frequencies(_SEARCH_BANDS, dtype)
    freqs_ref = _frequencies(_SEARCH_BANDS, torch.float64)
    for k in range(_SEARCH_BANDS):
        s, s_ref = x * freqs[k], x_ref * freqs_ref[k]
        err = max((torch.sin(s).double() - torch.sin(s_ref)).abs().max().item(),
                  (torch.cos(s).double() - torch.cos(s_ref)).abs().max().item())
        if not err <= tol:  # NaN counts as a failure
            return k
    return _SEARCH_BANDS


def max_safe_bands(coord_range: float, dtype: torch.dtype = torch.float32, tol: float = 1e-3) -> int:
    """Largest ``L`` whose bands all stay within ``tol`` of exact for ``|x| <= coord_range``.

    Evaluates ``sin`` and ``cos`` of ``2^k pi x`` exactly as :class:`PositionalEncoding` does,
    in ``dtype`` and in float64, on a grid of 100,001 points spanning
    ``[-coord_range, coord_range]`` (the grid is rounded to ``dtype`` first, so representing
    ``x`` is not counted as error), and returns the number of leading bands ``k = 0, 1, ...``
    whose max abs error is ``<= tol`` (at most 32). Results are cached.

    Measured on x86 CPU, float32, ``tol = 1e-3``: 13 (``r = 1``), 12 (``r = 2``), 11 (``r = 4``).
    float16 and bfloat16 give 0 at that tolerance (their own resolution near 1 is coarser).

    Args:
        coord_range: ``r > 0``, the largest ``|x|`` the encoding sees.
        dtype: the evaluation dtype (float32, bfloat16, float16); float64 is the reference.
        tol: allowed absolute error of each sin / cos feature.
    """
    if not (coord_range > 0 and math.isfinite(coord_range)):
        raise ValueError(f"coord_range must be positive and finite, got {coord_range}")
    if not dtype.is_floating_point:
        raise ValueError(f"dtype must be a floating dtype, got {dtype}")
    if dtype == torch.float64:
        raise ValueError("max_safe_bands measures against float64 evaluation; it cannot rate float64 itself "
                         "(float64 keeps 1e-3 to about 40 bands at unit range)")
    if not tol > 0:
        raise ValueError(f"tol must be positive, got {tol}")
    return _max_safe_bands(float(coord_range), dtype, float(tol))
