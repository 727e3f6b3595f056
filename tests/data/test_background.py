"""Background: the one background type of a fitted scene (targets, training rays, evaluation)."""

from __future__ import annotations

import pytest
import torch

from anerf.data.background import BACKGROUND_KINDS, Background


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_resolve_auto_follows_the_alpha_channel():
    assert Background.resolve("auto", has_alpha=True).kind == "white"
    assert Background.resolve("auto", has_alpha=True, alpha_background="random").kind == "random"
    assert Background.resolve("auto", has_alpha=False, alpha_background="random").kind == "none"
    assert Background.resolve("black", has_alpha=True, alpha_background="random").kind == "black"  # named wins
    with pytest.raises(ValueError, match="grey"):
        Background("grey")
    assert str(Background("random")) == "random" and set(BACKGROUND_KINDS) == {"white", "black", "random", "none"}


def test_ray_colors_of_each_kind():
    assert torch.equal(Background("white").ray_colors(4), torch.ones(3))
    assert torch.equal(Background("black").ray_colors(4), torch.zeros(3))
    assert Background("none").ray_colors(4) is None
    a = Background("random").ray_colors(1000, _gen(10))
    assert a.shape == (1000, 3) and (a >= 0).all() and (a < 1).all()
    assert torch.equal(a, Background("random").ray_colors(1000, _gen(10)))
    # the same draws as torch.rand on the generator: a run's random stream does not depend on this type
    assert torch.equal(a, torch.rand(1000, 3, generator=_gen(10)))
    assert abs(a.mean().item() - 0.5) < 0.03 and a.std(0).min() > 0.25
    with pytest.raises(ValueError, match="single colour"):
        Background("random").color


def test_targets_composite_over_the_colour_and_random_per_ray():
    g = _gen(3)
    rgb, alpha = torch.rand(2, 4, 5, 3, generator=g), torch.rand(2, 4, 5, 1, generator=g)
    images = torch.cat([rgb, alpha], -1)
    torch.testing.assert_close(Background("white").composite_targets(images), rgb * alpha + 1 - alpha)
    torch.testing.assert_close(Background("black").composite_targets(images), rgb * alpha)
    premult = Background("random").composite_targets(images)
    assert premult.shape == (2, 4, 5, 4)
    colors = torch.rand(40, 3, generator=g)
    per_ray = Background.composite_per_ray(premult.reshape(-1, 4), colors)
    torch.testing.assert_close(per_ray, (rgb * alpha).reshape(-1, 3) + (1 - alpha.reshape(-1, 1)) * colors)
    # over white per ray = the white targets: random training and white evaluation agree
    torch.testing.assert_close(Background.composite_per_ray(premult.reshape(-1, 4), torch.ones(40, 3)),
                               Background("white").composite_targets(images).reshape(-1, 3))
    assert torch.equal(Background("white").composite_targets(rgb), rgb)  # RGB images as they are


def test_evaluation_background_is_fixed():
    assert Background("random").for_evaluation() == Background("white")
    assert Background("black").for_evaluation() == Background("black")
    assert Background("none").for_evaluation().color is None
    assert not Background("none").composites and Background("random").composites
