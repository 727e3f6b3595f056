"""load_image_folder: crop + resize numbers against PIL and block means, RGBA over white,
16-bit, order / recursion / max_images, and every error case (messages name the file or folder)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from anerf.data.parsers import DatasetError, ImageFolder, list_image_files, load_image_folder


def _pattern(h: int, w: int, seed: int = 0) -> np.ndarray:
    """(H, W, 3) uint8: x ramp, y ramp, a smooth product of sines plus a seed-dependent offset."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    r = xx / (w - 1)
    g = yy / (h - 1)
    b = 0.5 + 0.4 * np.sin(xx / 7.0 + seed) * np.cos(yy / 5.0)
    return np.round(np.stack([r, g, b], -1) * 255).astype(np.uint8)


def _save(path, arr: np.ndarray, mode: str | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(arr, mode=mode).save(path) if mode else Image.fromarray(arr).save(path)


def _pil_bilinear(arr: np.ndarray, size: int) -> np.ndarray:
    """Independent reference: PIL's antialiased bilinear resize, per channel on float images."""
    chans = [np.asarray(Image.fromarray(np.ascontiguousarray(arr[..., c]), mode="F").resize(
        (size, size), Image.BILINEAR)) for c in range(arr.shape[-1])]
    return np.stack(chans, -1)


# ---------------------------------------------------------------------- numbers
def test_celeba_crop_108_resize_64_matches_pil(tmp_path):
    """GRAF's CelebA recipe: 178 x 218 -> centred 108 square at (35, 55) -> 64 (non-integer factor)."""
    for i in range(3):
        _save(tmp_path / f"{i:06d}.png", _pattern(218, 178, seed=i))
    data = load_image_folder(tmp_path, 64, center_crop=108)
    assert isinstance(data, ImageFolder) and len(data) == 3
    assert data.images.shape == (3, 64, 64, 3) and data.images.dtype == torch.float32
    assert data.source_size == (178, 218) and data.crop_box == (35, 55, 108)
    assert [p.name for p in data.paths] == ["000000.png", "000001.png", "000002.png"]
    for i in range(3):
        src = _pattern(218, 178, seed=i).astype(np.float32) / 255
        ref = _pil_bilinear(src[55:163, 35:143], 64)
        np.testing.assert_allclose(data.images[i].numpy(), ref, atol=1e-5)


def test_square_crop_integer_factor_is_block_mean(tmp_path):
    """160 x 128 (W x H) -> largest centred square 128 at left 16 -> 32: exact 4 x 4 block means."""
    _save(tmp_path / "a.png", _pattern(128, 160))
    data = load_image_folder(tmp_path, 32)  # center_crop="square" by default
    assert data.crop_box == (16, 0, 128)
    crop = _pattern(128, 160).astype(np.float64)[:, 16:144] / 255
    ref = crop.reshape(32, 4, 32, 4, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(data.images[0].numpy(), ref, atol=1e-6)


def test_odd_margin_crop_offset_is_floor(tmp_path):
    _save(tmp_path / "a.png", _pattern(9, 14))
    data = load_image_folder(tmp_path, 9, center_crop="square")
    assert data.crop_box == (2, 0, 9)  # (14 - 9) // 2
    np.testing.assert_allclose(data.images[0].numpy(), _pattern(9, 14)[:, 2:11] / 255, atol=1e-7)


def test_no_crop_same_size_is_exact(tmp_path):
    arr = _pattern(16, 16)
    _save(tmp_path / "x.png", arr)
    data = load_image_folder(tmp_path, 16, center_crop=None)
    np.testing.assert_array_equal(data.images[0].numpy(), arr.astype(np.float32) / 255)


def test_rgba_composited_over_white(tmp_path):
    rgb = _pattern(8, 8)
    alpha = np.linspace(0, 255, 64).reshape(8, 8).round().astype(np.uint8)
    _save(tmp_path / "a.png", np.concatenate([rgb, alpha[..., None]], -1), mode="RGBA")
    data = load_image_folder(tmp_path, 8)
    a = alpha[..., None].astype(np.float64) / 255
    ref = rgb / 255 * a + (1 - a)
    np.testing.assert_allclose(data.images[0].numpy(), ref, atol=1e-6)
    assert data.images[0, 0, 0].tolist() == [1.0, 1.0, 1.0]  # alpha 0 -> white


def test_16_bit_png_keeps_precision(tmp_path):
    import cv2

    arr = (np.arange(4 * 4 * 3).reshape(4, 4, 3) * 1000 + 7).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "deep.png"), arr[..., ::-1])  # OpenCV writes BGR
    data = load_image_folder(tmp_path, 4)
    np.testing.assert_allclose(data.images[0].numpy(), arr / 65535.0, atol=1e-7)


def test_order_recursion_max_images_and_jpeg(tmp_path):
    for rel in ["b/2.png", "a/10.png", "a/9.PNG", "c.jpg", "notes.txt", ".hidden/z.png"]:
        p = tmp_path / rel
        if rel.endswith(".txt"):
            p.write_text("not an image")
        else:
            _save(p, _pattern(10, 12))  # format from the extension (JPEG for c.jpg)
    names = [p.relative_to(tmp_path).as_posix() for p in list_image_files(tmp_path)]
    assert names == ["a/10.png", "a/9.PNG", "b/2.png", "c.jpg"]  # sorted relative paths, hidden skipped
    data = load_image_folder(tmp_path, 4)
    assert [p.relative_to(tmp_path).as_posix() for p in data.paths] == names
    assert data.images.shape == (4, 4, 4, 3) and 0 <= data.images.min() and data.images.max() <= 1
    assert len(load_image_folder(tmp_path, 4, max_images=2)) == 2
    flat = load_image_folder(tmp_path, 4, recursive=False)
    assert [p.name for p in flat.paths] == ["c.jpg"]
    again = load_image_folder(tmp_path, 4, progress=True)
    torch.testing.assert_close(again.images, data.images, rtol=0, atol=0)


# ---------------------------------------------------------------------- errors
def test_missing_path_and_file_instead_of_folder(tmp_path):
    with pytest.raises(DatasetError, match="does not exist") as e:
        load_image_folder(tmp_path / "nope", 8)
    assert "nope" in str(e.value)
    f = tmp_path / "one.png"
    _save(f, _pattern(4, 4))
    with pytest.raises(DatasetError, match="folder"):
        load_image_folder(f, 8)


def test_empty_folder_names_folder_and_extensions(tmp_path):
    folder = tmp_path / "celeba"
    folder.mkdir()
    (folder / "readme.txt").write_text("hi")
    with pytest.raises(DatasetError) as e:
        load_image_folder(folder, 8)
    msg = str(e.value)
    assert "celeba" in msg and ".png" in msg and ".jpg" in msg and "no image files" in msg
    _save(folder / "sub" / "x.png", _pattern(4, 4))
    with pytest.raises(DatasetError, match="recursive=False"):
        load_image_folder(folder, 8, recursive=False)


@pytest.mark.parametrize("mode", ["L", "LA", "I;16"])
def test_grayscale_rejected_naming_file(tmp_path, mode):
    _save(tmp_path / "a.png", _pattern(6, 6))
    channel = _pattern(6, 6)[..., 0]
    if mode == "I;16":  # 16-bit grayscale PNG
        gray = Image.fromarray(channel.astype(np.uint16) * 257)
    else:
        gray = Image.fromarray(channel).convert(mode)
    assert gray.mode == mode
    gray.save(tmp_path / "b_gray.png")
    with pytest.raises(DatasetError, match="grayscale") as e:
        load_image_folder(tmp_path, 4)
    assert "b_gray.png" in str(e.value) and "RGB" in str(e.value)


def test_mixed_sizes_name_two_files_and_sizes(tmp_path):
    _save(tmp_path / "a.png", _pattern(10, 12))
    _save(tmp_path / "b.png", _pattern(10, 12))
    _save(tmp_path / "c_big.png", _pattern(20, 16))
    with pytest.raises(DatasetError) as e:
        load_image_folder(tmp_path, 4)
    msg = str(e.value)
    assert "a.png" in msg and "12x10" in msg and "c_big.png" in msg and "16x20" in msg


def test_corrupt_and_truncated_files_named(tmp_path):
    _save(tmp_path / "a.png", _pattern(8, 8))
    (tmp_path / "b_garbage.png").write_bytes(b"this is not a png at all" * 10)
    with pytest.raises(DatasetError, match="not a readable image") as e:
        load_image_folder(tmp_path, 4)
    assert "b_garbage.png" in str(e.value)
    (tmp_path / "b_garbage.png").unlink()
    good = (tmp_path / "a.png").read_bytes()
    (tmp_path / "c_trunc.png").write_bytes(good[: len(good) // 2])  # header intact, data cut
    with pytest.raises(DatasetError, match="readable") as e:
        load_image_folder(tmp_path, 4)
    assert "c_trunc.png" in str(e.value)


def test_crop_argument_errors(tmp_path):
    _save(tmp_path / "a.png", _pattern(10, 12))
    with pytest.raises(DatasetError, match="not square"):
        load_image_folder(tmp_path, 4, center_crop=None)
    with pytest.raises(ValueError, match="center_crop=11"):
        load_image_folder(tmp_path, 4, center_crop=11)
    with pytest.raises(ValueError, match="center_crop"):
        load_image_folder(tmp_path, 4, center_crop="middle")
    with pytest.raises(ValueError, match="resolution"):
        load_image_folder(tmp_path, 0)
    with pytest.raises(ValueError, match="max_images"):
        load_image_folder(tmp_path, 4, max_images=0)
