"""Image collections for adversarial training: layouts, what the data decides, and the no-adversarial ablation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from PIL import Image

from anerf.data.collections import detect_layout, load_collection
from anerf.data.parsers import DatasetError
from anerf.data.prepare import PrepareOptions, procedural_sources
from anerf.data.prepare_collection import prepare_collection


@pytest.fixture(scope="module")
def chairs(tmp_path_factory):
    out = tmp_path_factory.mktemp("chairs")
    options = PrepareOptions(views=5, resolution=32, sampler="hemisphere", sampler_options={"radius": 2.5}, seed=0)
    prepare_collection(procedural_sources(3), out, options, show_progress=False)
    return out


def test_prepared_collection_carries_its_pose_prior_fov_and_poses(chairs):
    assert detect_layout(chairs) == "prepared"
    col = load_collection(chairs, 16)
    n_train = len(col)
    assert col.images.shape == (n_train, 16, 16, 3) and col.images.dtype == torch.uint8
    assert col.pose_prior["name"] == "hemisphere" and col.pose_prior["options"]["radius"] == 2.5
    assert col.background == [1.0, 1.0, 1.0]  # RGBA renders -> composited over white
    assert col.poses.shape == (n_train, 4, 4)
    # every real camera sits on the prior's sphere and looks at its centre
    centres = col.poses[:, :3, 3]
    torch.testing.assert_close(centres.norm(dim=-1), torch.full((n_train,), 2.5), atol=1e-4, rtol=0)
    # the fov survives the resize (Blender rule on the original 32 px cameras)
    import json

    manifest = json.loads(next(chairs.glob("*/manifest.json")).read_text())
    assert col.fov_x == pytest.approx(math.radians(manifest["fov_deg"]), abs=1e-4)
    x = col.batch(torch.tensor([0, 1]))
    assert x.shape == (2, 3, 16, 16) and x.min() >= -1 and x.max() <= 1


def test_prepared_collection_keeps_the_renders_alpha_as_object_masks(chairs):
    from anerf.data.depth_views import load_depth_views

    col = load_collection(chairs, 32)  # the stored size: no resize
    folder = sorted(p.parent for p in chairs.glob("*/manifest.json"))[0]
    mask = load_depth_views(folder, "train", load_rgb=False).mask.float()  # the stored masks of object 0
    n = mask.shape[0]
    assert col.alphas.shape == (len(col), 32, 32) and col.alphas.dtype == torch.uint8
    # anti-aliased alpha against the stored mask (the pixel centres that hit the mesh): every hit pixel is
    # more than half covered, and the coverage adds only edge pixels (thin parts: up to a third more)
    a, m = col.alphas[:n].float() / 255.0 > 0.5, mask > 0.5
    assert (a & m).sum() >= 0.97 * m.sum() and a.sum() <= 1.4 * m.sum()
    assert not (a & (col.images[:n] == 255).all(-1)).any()  # never on a white background pixel
    x = col.batch(torch.tensor([0, 1]), alpha=True)
    assert x.shape == (2, 4, 32, 32)
    torch.testing.assert_close(x[:, :3], col.batch(torch.tensor([0, 1])))  # colour unchanged
    torch.testing.assert_close(x[:, 3], col.alphas[:2].float() / 127.5 - 1.0)
    # where the alpha is 0 the colour is the white background
    bg = col.alphas[0] == 0
    assert (col.images[0][bg] == 255).all()
    small = load_collection(chairs, 16)  # resized with the colour's area filter
    torch.testing.assert_close(small.alphas[0].float(), torch.nn.functional.avg_pool2d(
        col.alphas[0].float()[None, None], 2)[0, 0], atol=1.0, rtol=0)


def test_discriminator_sees_the_silhouette_with_disc_alpha(chairs, tmp_path):
    from anerf.config import GanConfig, TriplaneConfig
    from anerf.models.gan.registry import build_discriminator
    from anerf.train.adversarial import train

    cfg = GanConfig(preset="test", model="triplane", resolution=16, full_frames=True, patch_size=16,
                    min_scale=1.0, max_scale=1.0, shape_dim=4, appearance_dim=2, num_samples=6, batch_size=2,
                    triplane=TriplaneConfig(features=4, base_channels=16, mapping_width=16, hidden=8),
                    disc_channels=8, disc_max_channels=16, disc_alpha=True, iters=2, eval_every=0, log_every=1,
                    sample_every=10, checkpoint_every=10, render_chunk=512, pose_source="data")
    assert build_discriminator(cfg).in_channels == 4
    out = train(chairs, tmp_path / "run", cfg, progress=False)
    assert out["step"] == 2 and np.isfinite(out["g_loss"]) and np.isfinite(out["d_loss"])


def test_no_adversarial_ablation_trains_on_posed_data(chairs, tmp_path):
    from anerf.config import FieldConfig, GanConfig
    from anerf.train.adversarial import train

    cfg = GanConfig(preset="test", resolution=16, field=FieldConfig(pos_bands=2, dir_bands=1, width=16, depth=2,
                                                                     skips=(), color_width=8, view_dependent=False),
                    shape_dim=2, appearance_dim=2, num_samples=6, patch_size=8, adversarial=False, batch_size=2,
                    iters=3, eval_every=0, log_every=1, sample_every=10, checkpoint_every=10, render_chunk=512)
    from anerf.train.checkpoints import load_checkpoint

    # one step, then the rest: without the adversary D is never trained (its weights stay as built)
    # while G learns from the real views at their poses
    first = train(chairs, tmp_path / "run", cfg, progress=False, max_steps=1)
    s1 = load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt")
    out = train(chairs, tmp_path / "run", cfg, progress=False)
    s3 = load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt")
    assert (first["step"], s1["step"], out["step"], s3["step"]) == (1, 1, 3, 3)
    assert all(torch.equal(s1["D"][k], s3["D"][k]) for k in s3["D"])
    assert not all(torch.equal(s1["G"][k], s3["G"][k]) for k in s3["G"])
    assert np.isfinite(out["g_loss"]) and out["g_loss"] > 0.0  # an MSE of renders against real views


def test_image_folder_background_from_borders(tmp_path):
    folder = tmp_path / "faces"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        img = rng.integers(0, 255, (24, 24, 3)).astype(np.uint8)
        Image.fromarray(img).save(folder / f"{i}.png")
    col = load_collection(folder, 8)
    assert col.kind == "image_folder" and col.background is None and col.poses is None
    assert col.pose_prior["name"] == "gaussian"
    plain = tmp_path / "plain"
    plain.mkdir()
    for i in range(3):
        img = np.full((24, 24, 3), 200, np.uint8)
        img[8:16, 8:16] = rng.integers(0, 255, (8, 8, 3))
        Image.fromarray(img).save(plain / f"{i}.png")
    assert load_collection(plain, 8).background == pytest.approx([200 / 255] * 3, abs=2e-3)


def test_bad_layouts_name_the_path(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        load_collection(tmp_path / "nope", 16)
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(DatasetError, match="expected a folder"):
        load_collection(f, 16)
