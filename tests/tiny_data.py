"""Tiny prepared collections for the trainers' tests (importable: conftest puts tests/ on sys.path)."""

from __future__ import annotations

from pathlib import Path


def prepare_posed_chairs(out: Path, objects: int, views: int, resolution: int) -> Path:
    """Procedural chairs at 3D Chairs-style cameras (radius 2.5, continuous angles) into ``out``."""
    from anerf.data.prepare import demo_chair_options, procedural_sources
    from anerf.data.prepare_collection import prepare_collection

    prepare_collection(procedural_sources(objects), out, demo_chair_options(views=views, resolution=resolution),
                       show_progress=False)
    return out


def make_llff_scene(root: Path, n: int = 20, size: tuple[int, int] = (12, 9)) -> Path:
    """A small LLFF scene: ``n`` cameras on a 5-wide grid in a plane, looking along LLFF's -back axis,
    hwf stored at 8x the image size (``images_8``), depth bounds 2..10; smooth random images."""
    import imageio.v3 as iio
    import numpy as np

    w, h = size
    rows = []
    for i in range(n):
        m = np.zeros((3, 5))
        m[:, 0], m[:, 1], m[:, 2] = [0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]  # down, right, back
        m[:, 3] = [0.2 * (i % 5), 0.1 * (i // 5), 0.0]
        m[:, 4] = [8 * h, 8 * w, 8 * 10.0]
        rows.append(np.concatenate([m.ravel(), [2.0, 10.0]]))
    root.mkdir(parents=True, exist_ok=True)
    np.save(root / "poses_bounds.npy", np.stack(rows))
    (root / "images_8").mkdir(exist_ok=True)
    rng = np.random.default_rng(0)
    base = rng.random((h, w, 3))
    for i in range(n):
        img = np.clip(base + 0.05 * rng.random((h, w, 3)), 0, 1)
        iio.imwrite(root / "images_8" / f"img{i:03d}.png", (img * 255).astype(np.uint8))
    return root
