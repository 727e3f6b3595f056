"""A GAN run rendered at another resolution than it was trained at (``anerf eval / sample --resolution``).

The reference is the camera itself: resizing the intrinsics keeps every ray, so the rays through the 16 px
image's pixel centres, cast from the 32 px camera at their 32 px coordinates (``u32 = 2 u16 + 0.5``), render
the 16 px image exactly.
"""

from __future__ import annotations

import json
import math

import imageio.v3 as iio
import pytest
import torch

from anerf.models.gan import registry
from tiny_configs import sphere_settings



def _tiny_triplane(**kw):
    from tiny_configs import tiny_chairs_tiny

    return tiny_chairs_tiny(**{"eval_every": 0, **kw})


def test_a_resized_generator_casts_the_same_rays():
    torch.manual_seed(0)
    G, _ = registry.build_models(_tiny_triplane(), sphere_settings())
    G.eval()
    fx16 = float(G.intrinsics.fx)
    assert fx16 == pytest.approx(8.0 / math.tan(math.radians(20.0)), rel=1e-5)  # 16 px across 40 degrees
    zs, za = G.sample_latents(2, torch.Generator().manual_seed(1))
    c2w = G.sample_poses(2, torch.Generator().manual_seed(2))
    with torch.no_grad():
        low = G.render(zs, za, c2w, training=False)
        G.set_output_resolution(32)
        assert G.resolution == (32, 32)
        assert float(G.intrinsics.fx) == pytest.approx(2.0 * fx16, rel=1e-6)
        assert float(G.intrinsics.cx) == pytest.approx(15.5, abs=1e-6)
        high = G.render(zs, za, c2w, training=False)
        assert high["rgb"].shape == (2, 3, 32, 32) and high["opacity"].shape == (2, 32, 32)
        # the 16 px pixel centres as a grid_sample grid over the 32 px image (align_corners: u = (g + 1) / 2 * 31)
        u = 2.0 * torch.arange(16, dtype=torch.float32) + 0.5
        g = 2.0 * u / 31.0 - 1.0
        gy, gx = torch.meshgrid(g, g, indexing="ij")
        grid = torch.stack([gx, gy], -1)[None].expand(2, -1, -1, -1)
        same = G.render(zs, za, c2w, grid, training=False)
    for key in ("rgb", "opacity", "depth"):
        torch.testing.assert_close(same[key], low[key], atol=2e-5, rtol=1e-4)
    assert (high["opacity"] > 0.01).any()  # not an empty render compared with an empty one


def test_generators_of_a_fixed_size_say_so():
    from anerf.config import HologanConfig

    cfg = _tiny_triplane(model="hologan", disc_alpha=False, hologan=HologanConfig(
        base_channels=16, volume_resolution=8, volume_channels=8, projection_channels=16, image_channels=8))
    G, _ = registry.build_models(cfg, sphere_settings())
    with pytest.raises(ValueError, match="HoloGenerator renders 16 x 16 px only"):
        G.set_output_resolution(32)
    G.set_output_resolution(16)  # asking for the trained size is fine
    tri, _ = registry.build_models(_tiny_triplane(), sphere_settings())
    with pytest.raises(ValueError, match="must be positive"):
        tri.set_output_resolution(0)


@pytest.fixture(scope="module")
def run_and_chairs(tmp_path_factory):
    from tiny_data import prepare_posed_chairs

    from anerf.train.adversarial import train

    chairs = prepare_posed_chairs(tmp_path_factory.mktemp("chairs"), objects=3, views=6, resolution=32)
    out = tmp_path_factory.mktemp("res_run") / "run"
    train(chairs, out, _tiny_triplane(), progress=False, feature_space="pixels")  # trained at 16 px
    return out, chairs


def test_eval_and_sample_at_twice_the_trained_resolution(run_and_chairs, tmp_path, capsys):
    from anerf.cli import main

    run, _ = run_and_chairs
    assert main(["eval", str(run), "--n", "4", "--features", "pixels", "--shapes", "0", "--resolution", "32"]) == 0
    rep = json.loads((run / "eval_pixels_32px.json").read_text())
    assert (rep["resolution"], rep["trained_resolution"]) == (32, 16)
    assert math.isfinite(rep["fid"]) and rep["silhouette"]["fake_nn_iou"] >= 0.0
    assert not (run / "eval_pixels.json").exists()  # the trained resolution's report is a file of its own
    out = tmp_path / "samples"
    assert main(["sample", str(run), "--n", "4", "--out", str(out), "--frames", "2", "--resolution", "32"]) == 0
    grid16 = tmp_path / "samples16"
    assert main(["sample", str(run), "--n", "4", "--out", str(grid16), "--frames", "2"]) == 0
    big, small = iio.imread(out / "identities.png"), iio.imread(grid16 / "identities.png")
    assert big.shape[0] > small.shape[0] and big.shape[1] > small.shape[1]  # 2 x 2 tiles of 32 px vs 16 px
    capsys.readouterr()


def test_resolution_is_refused_for_fit_runs_and_fixed_size_models(run_and_chairs, tmp_path, capsys):
    from anerf.cli import main
    from anerf.train.adversarial import train

    _, chairs = run_and_chairs
    holo = tmp_path / "holo"
    from anerf.config import HologanConfig

    train(chairs, holo, _tiny_triplane(model="hologan", disc_alpha=False, iters=1, hologan=HologanConfig(
        base_channels=16, volume_resolution=8, volume_channels=8, projection_channels=16, image_channels=8)),
        progress=False)
    assert main(["eval", str(holo), "--n", "4", "--features", "pixels", "--resolution", "32"]) == 2
    assert "the hologan generator: HoloGenerator renders 16 x 16 px only" in capsys.readouterr().err
