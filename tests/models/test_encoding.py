"""Positional encoding: layout and values, BARF annealing, auto bands (Nyquist), float32 safe bands."""

from __future__ import annotations

import itertools
import math
import warnings

import pytest
import torch

from anerf.geometry import Cameras, Intrinsics, look_at, pixel_footprint
from anerf.models.fields.encodings.positional import (
    PositionalEncoding,
    PrecisionWarning,
    auto_num_bands,
    max_safe_bands,
)


def reference_encoding(x: torch.Tensor, num_bands: int, include_input: bool = True) -> torch.Tensor:
    """Direct loop over bands, in x's dtype: [p, sin(2^0 pi p), cos(2^0 pi p), ...]."""
    parts = [x] if include_input else []
    for k in range(num_bands):
        parts.append(torch.sin(2.0 ** k * math.pi * x))
        parts.append(torch.cos(2.0 ** k * math.pi * x))
    return torch.cat(parts, dim=-1)


# ---------------------------------------------------------------------- layout and values
@pytest.mark.parametrize("in_dim,bands,include,expected", [(3, 10, True, 63), (3, 4, True, 27), (3, 10, False, 60),
                                                            (2, 0, True, 2), (1, 6, True, 13)])
def test_out_dim_and_leading_shapes(in_dim, bands, include, expected):
    enc = PositionalEncoding(in_dim, bands, include_input=include)
    assert enc.out_dim == expected
    for lead in [(), (5,), (2, 3, 4), (0,)]:
        assert enc(torch.zeros(*lead, in_dim)).shape == (*lead, expected)


def test_values_match_loop_in_float64():
    x = torch.rand(2, 7, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 4 - 2
    for include in (True, False):
        out = PositionalEncoding(3, 8, include_input=include)(x)
        assert out.dtype == torch.float64
        torch.testing.assert_close(out, reference_encoding(x, 8, include), rtol=0, atol=1e-12)


def test_float32_close_to_float64_at_low_bands():
    x = torch.rand(1000, 3, generator=torch.Generator().manual_seed(1)) * 2 - 1
    out = PositionalEncoding(3, 6)(x)
    assert out.dtype == torch.float32
    assert (out.double() - reference_encoding(x.double(), 6)).abs().max() < 1e-5


def test_rejects_bad_arguments():
    with pytest.raises(ValueError):
        PositionalEncoding(3, -1)
    with pytest.raises(ValueError):
        PositionalEncoding(0, 4)
    with pytest.raises(ValueError):
        PositionalEncoding(3, 0, include_input=False)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        PositionalEncoding(3, 4)(torch.zeros(5, 2))


# ---------------------------------------------------------------------- annealing
def test_annealing_progress_zero_keeps_only_identity():
    x = torch.rand(10, 3, generator=torch.Generator().manual_seed(2)) * 2 - 1
    enc = PositionalEncoding(3, 5)
    enc.set_progress(0.0)
    out = enc(x)
    assert torch.equal(out[..., :3], x)
    assert torch.count_nonzero(out[..., 3:]) == 0


def test_annealing_progress_one_is_plain_encoding():
    x = torch.rand(10, 3, generator=torch.Generator().manual_seed(3)) * 2 - 1
    enc = PositionalEncoding(3, 5)
    plain = enc(x)
    enc.set_progress(0.3)
    enc.set_progress(1.0)
    assert torch.equal(enc(x), plain)
    enc.set_progress(7.0)  # clamped to 1
    assert enc.progress == 1.0 and torch.equal(enc(x), plain)


def test_annealing_window_weights():
    enc = PositionalEncoding(1, 4)
    enc.set_progress(0.375)  # alpha = 1.5: band 0 full, band 1 half (cosine window), bands 2, 3 off
    w = enc.band_weights(torch.float64)
    torch.testing.assert_close(w, torch.tensor([1.0, 0.5, 0.0, 0.0], dtype=torch.float64))
    x = torch.tensor([[0.3]], dtype=torch.float64)
    torch.testing.assert_close(enc(x), reference_encoding(x, 4) * torch.tensor([1, 1, 1, .5, .5, 0, 0, 0, 0]))
    with pytest.raises(ValueError):
        enc.set_progress(float("nan"))


# ---------------------------------------------------------------------- auto bands
def _cameras(distances, fov_deg=50.0, size=64):
    """Cameras at the given distances from the origin (different azimuths), looking at it."""
    eyes = torch.tensor([[d * math.cos(i), d * math.sin(i), 0.0] for i, d in enumerate(distances)])
    return Cameras(Intrinsics.from_fov(math.radians(fov_deg), size, size), look_at(eyes))


def test_auto_bands_by_hand():
    # 64 px across 50 deg: fx = 32 / tan(25 deg) = 68.62 px. Camera 2.5 from the centre of a unit
    # sphere: nearest surface at 1.5, one pixel covers 1.5 / 68.62 = 0.02186 there.
    fx = 32.0 / math.tan(math.radians(25.0))
    assert fx == pytest.approx(68.62, abs=0.01)
    cams = _cameras([2.5])
    assert cams.centers.norm(dim=-1).item() == pytest.approx(2.5, abs=1e-6)
    f = pixel_footprint(cams, (0.0, 0.0, 0.0), 1.0)
    assert f == pytest.approx(1.5 / fx, rel=1e-5)
    # Band k has period 2 / 2^k; it needs >= 2 footprints = 0.0437: band 5 (0.0625) yes, band 6 (0.03125) no.
    assert 2 / 2 ** 5 >= 2 * f > 2 / 2 ** 6
    assert auto_num_bands(f) == 6
    # coord_scale 2 doubles the footprint in encoding units: one band fewer.
    assert auto_num_bands(pixel_footprint(cams, (0.0, 0.0, 0.0), 1.0, coord_scale=2.0)) == 5
    # A camera at 6.5: footprint 5.5 / 68.62 = 0.080, log2(12.5) = 3.6 -> 4 bands.
    assert auto_num_bands(pixel_footprint(_cameras([6.5]), (0, 0, 0), 1.0)) == 4


def test_auto_bands_saturate_for_a_camera_inside_the_sphere():
    # A camera inside the sphere: depth clamped to a tiny positive value (tests/geometry/test_cameras.py),
    # bands saturate.
    f = pixel_footprint(_cameras([0.5]), (0, 0, 0), 1.0)
    assert auto_num_bands(f, max_bands=12) == 12


def test_auto_num_bands_edges():
    assert auto_num_bands(1 / 32) == 6  # band 5 period 1/16 is exactly 2 footprints: kept
    assert auto_num_bands(1 / 32 * 1.001) == 5
    assert auto_num_bands(1.0) == 1  # band 0, period 2, spans exactly 2 footprints
    assert auto_num_bands(3.0) == 0
    assert auto_num_bands(1e-9) == 16 and auto_num_bands(1e-9, max_bands=8) == 8
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError):
            auto_num_bands(bad)


# ---------------------------------------------------------------------- float32 precision
def test_max_safe_bands_figures_and_monotone():
    ranges = [0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 8.0, 64.0]
    safe = [max_safe_bands(r) for r in ranges]
    assert all(a >= b for a, b in itertools.pairwise(safe)), dict(zip(ranges, safe))
    assert (max_safe_bands(1.0), max_safe_bands(2.0), max_safe_bands(4.0)) == (13, 12, 11)
    # Powers of two reproduce the next band's products exactly: one band per doubling.
    assert max_safe_bands(0.5) == 14 and max_safe_bands(8.0) == 10
    assert max_safe_bands(1.0, tol=1e-2) > max_safe_bands(1.0) > max_safe_bands(1.0, tol=1e-4)


@pytest.mark.parametrize("coord_range", [1.0, 2.0, 4.0])
def test_max_safe_bands_claim_holds_for_the_module(coord_range):
    tol = 1e-3
    L = max_safe_bands(coord_range)
    g = torch.Generator().manual_seed(4)
    x = torch.cat([(torch.rand(20_000, 1, generator=g) * 2 - 1) * coord_range,
                   torch.linspace(-coord_range, coord_range, 100_001)[:, None]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PrecisionWarning)
        enc = PositionalEncoding(1, L + 1)
    err = (enc(x).double() - reference_encoding(x.double(), L + 1)).abs()  # (N, 1 + 2 (L + 1))
    assert err[:, : 1 + 2 * L].max() <= tol  # the claimed bands
    assert err[:, 1 + 2 * L:].max() > tol  # the next band already fails


def test_max_safe_bands_rejects_bad_arguments():
    with pytest.raises(ValueError, match="float64"):
        max_safe_bands(1.0, torch.float64)
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError):
            max_safe_bands(bad)
    with pytest.raises(ValueError):
        max_safe_bands(1.0, torch.int32)


def test_guard_warns_beyond_float32_unit_range():
    safe = max_safe_bands(1.0, torch.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PositionalEncoding(3, safe)
        PositionalEncoding(3, 10)
    with pytest.warns(PrecisionWarning, match=f"num_bands={safe + 1} exceeds the {safe} bands"):
        PositionalEncoding(3, safe + 1)
