"""DiffAugment of D's inputs: translations against a numpy reference with clamped borders, cutout against
a hand-built mask, gradients through both, per-sample draws, and the policy checks of the config."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from anerf.config import GanConfig
from anerf.models.gan.augment import augment_images, cutout_images, parse_augment_policy, translate_images


def _reference_shift(img: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """out[c, y, x] = img[c, clamp(y - dy), clamp(x - dx)] (edges repeated)."""
    _, h, w = img.shape
    ys = np.clip(np.arange(h) - dy, 0, h - 1)
    xs = np.clip(np.arange(w) - dx, 0, w - 1)
    return img[:, ys][:, :, xs]


def test_translation_matches_a_clamped_shift_per_sample():
    g = torch.Generator().manual_seed(0)
    images = torch.rand(3, 4, 9, 11, generator=g)
    shifts = torch.tensor([[2, -1], [0, 0], [-3, 4]])
    out = translate_images(images, shifts)
    for b in range(3):
        ref = _reference_shift(images[b].numpy(), int(shifts[b, 0]), int(shifts[b, 1]))
        np.testing.assert_array_equal(out[b].numpy(), ref)
    assert torch.equal(out[1], images[1])  # a zero shift is the identity


def test_translation_moves_an_object_and_keeps_a_constant_background():
    img = torch.ones(1, 1, 8, 8)  # white background
    img[0, 0, 3, 4] = -1.0  # one dark pixel at (x 4, y 3)
    out = translate_images(img, torch.tensor([[2, 1]]))
    assert out[0, 0, 4, 6] == -1.0 and (out < 0).sum() == 1  # moved to (x 6, y 4), border stays white


def test_cutout_zeroes_exactly_a_clipped_square():
    images = torch.ones(2, 3, 10, 10)
    out = cutout_images(images, torch.tensor([[5, 5], [0, 9]]), 4)
    mask = np.ones((2, 10, 10))
    mask[0, 3:7, 3:7] = 0  # centre (5, 5), size 4: rows / cols 3..6
    mask[1, 7:10, 0:2] = 0  # centre (x 0, y 9): clipped at the left and bottom borders
    for c in range(3):
        np.testing.assert_array_equal(out[:, c].numpy(), mask)


def test_augment_is_differentiable_and_drawn_per_sample():
    x = torch.rand(6, 4, 16, 16, requires_grad=True)
    y = augment_images(x, ("translation", "cutout"), torch.Generator().manual_seed(1))
    y.sum().backward()
    g = x.grad
    assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0
    # each pixel's gradient counts how often the output copied it: hidden pixels 0, repeated edges > 1
    assert (g == 0).any() and (g > 1).any()
    # per-sample draws: the six augmented images are not one transformation of their inputs
    z = augment_images(torch.ones(6, 1, 16, 16), ("cutout",), torch.Generator().manual_seed(2))
    assert len({tuple(z[i, 0].flatten().tolist()) for i in range(6)}) > 1
    # same generator state, same augmentation (a resumed run repeats its draws)
    a = augment_images(x.detach(), ("translation", "cutout"), torch.Generator().manual_seed(3))
    b = augment_images(x.detach(), ("translation", "cutout"), torch.Generator().manual_seed(3))
    assert torch.equal(a, b)


def test_translation_bound_follows_the_fraction():
    img = torch.zeros(64, 1, 16, 16)
    img[:, :, 8, 8] = 1.0
    out = augment_images(img, ("translation",), torch.Generator().manual_seed(0), translation=0.125)
    ys, xs = torch.nonzero(out[:, 0] > 0.5, as_tuple=True)[1:]
    assert (xs - 8).abs().max() <= 2 and (ys - 8).abs().max() <= 2  # 0.125 x 16 = 2 px
    assert (xs - 8).abs().max() == 2  # and the bound is reached over 64 draws


def test_policy_parsing_and_config_errors():
    assert parse_augment_policy("") == ()
    assert parse_augment_policy("translation, cutout") == ("translation", "cutout")
    with pytest.raises(ValueError, match="disc_augment: unknown augmentation 'color'"):
        parse_augment_policy("translation,color")
    with pytest.raises(ValueError, match=r"GanConfig\.disc_augment: unknown augmentation 'flip'"):
        GanConfig(disc_augment="flip").validate()
    with pytest.raises(ValueError, match=r"GanConfig\.disc_augment: must be a word"):
        GanConfig(disc_augment=1).validate()
    with pytest.raises(ValueError, match="disc_augment: expected a comma-separated string"):
        parse_augment_policy(["translation"])
