"""Visual hull of silhouettes: conservative for a sphere seen from all sides (exact silhouettes by ray
casting), tight around it, no carving by views that do not see a cell, and the box of the hull's cells."""

from __future__ import annotations

import math

import pytest
import torch

from anerf.geometry import Cameras, Intrinsics, intersect_sphere, rays_from_cameras, sample_sphere
from anerf.geometry.spherical import poses_looking_at
from anerf.geometry.visual_hull import box_of_cells, distance_to_mask, visual_hull

CENTER = torch.tensor([0.2, -0.1, 0.15], dtype=torch.float64)
RADIUS = 0.5
BOX = torch.tensor([[-1.0] * 3, [1.0] * 3], dtype=torch.float64)


def _sphere_views(n: int, size: int = 48, fov: float = 0.7, distance: float = 3.0, coverage: bool = False):
    """``n`` views of the sphere and its silhouettes: pixels whose centre ray hits it, or (``coverage``)
    pixels any of whose 8 x 8 sub-pixel rays hits it (alpha > 0 of an anti-aliased render)."""
    pos = sample_sphere(n, distance, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    cams = Cameras(Intrinsics.from_fov(fov, size, size, batch=n, dtype=torch.float64), poses_looking_at(pos))
    sub = 8 if coverage else 1
    offsets = (torch.arange(sub, dtype=torch.float64) + 0.5) / sub - 0.5  # pixel (i, j) spans i -+ 0.5
    grid = torch.arange(size, dtype=torch.float64)[:, None] + offsets  # (size, sub)
    u = grid[None, :, None, :].expand(size, size, sub, sub)
    v = grid[:, None, :, None].expand(size, size, sub, sub)
    pixels = torch.stack([u, v], -1).reshape(1, -1, 2).expand(n, -1, -1)
    rays = rays_from_cameras(cams, pixels)
    _, _, hit = intersect_sphere(rays.origins.reshape(-1, 3), rays.directions.reshape(-1, 3), CENTER, RADIUS)
    return cams, hit.reshape(n, size, size, sub * sub).any(-1)


def _cell_distances(res: int):
    """Per cell: distance from CENTER to the nearest point and to the centre of the cell."""
    cell = (BOX[1] - BOX[0]) / res
    idx = torch.arange(res, dtype=torch.float64)
    ijk = torch.stack(torch.meshgrid(idx, idx, idx, indexing="ij"), -1)
    lo = BOX[0] + ijk * cell
    nearest = torch.maximum(torch.minimum(CENTER, lo + cell), lo)
    return (nearest - CENTER).norm(dim=-1), (lo + cell / 2 - CENTER).norm(dim=-1)


def test_sphere_hull_keeps_every_cell_the_sphere_touches_and_little_else():
    cams, masks = _sphere_views(40)
    res = 32
    hull = visual_hull(cams, masks, BOX, res)
    assert hull.shape == (res, res, res) and hull.dtype == torch.bool
    nearest, centre = _cell_distances(res)
    assert hull[nearest < RADIUS].all()  # conservative: no cell that holds part of the sphere is carved
    cell = 2.0 / res
    # tight: from 40 views the hull of a sphere hugs it; nothing survives two cells beyond it
    assert not hull[centre > RADIUS + 2 * cell * math.sqrt(3)].any()
    sphere_cells = (4 / 3 * math.pi * RADIUS**3) / cell**3
    assert sphere_cells < hull.sum().item() < 2.0 * sphere_cells


def test_coverage_silhouettes_need_no_slack():
    # with alpha > 0 wherever the object covers part of a pixel, the disc test alone is conservative;
    # a half-pixel error in the pixel-centre convention would carve cells the sphere touches
    cams, masks = _sphere_views(24, size=32, coverage=True)
    hull = visual_hull(cams, masks, BOX, 32, slack_px=0.0)
    nearest, _ = _cell_distances(32)
    assert hull[nearest < RADIUS].all()


def test_views_that_do_not_see_a_cell_do_not_carve_it():
    # one camera looking along -x: it sees the slab x in [-1, 1] only in a narrow cone; cells outside
    # its frustum (or on the border of it) are unconstrained
    pos = torch.tensor([[3.0, 0.0, 0.0]], dtype=torch.float64)
    cams = Cameras(Intrinsics.from_fov(0.3, 16, 16, dtype=torch.float64), poses_looking_at(pos))
    masks = torch.zeros(1, 16, 16, dtype=torch.bool)  # the view sees nothing at all
    hull = visual_hull(cams, masks, BOX, 16)
    # every cell inside the frustum is carved, the cells seen at wide angles are kept
    idx = (torch.arange(16, dtype=torch.float64) + 0.5) / 16 * 2 - 1
    c = torch.stack(torch.meshgrid(idx, idx, idx, indexing="ij"), -1)
    angle = torch.atan2((c[..., 1:] ** 2).sum(-1).sqrt(), 3.0 - c[..., 0])
    assert not hull[angle < 0.05].any()
    assert hull[angle > 0.3].all()
    # a camera behind which cells lie (inside the box) does not carve them either
    inside = Cameras(Intrinsics.from_fov(1.0, 16, 16, dtype=torch.float64),
                     poses_looking_at(torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64), target=(1.0, 0.0, 0.0)))
    hull = visual_hull(inside, masks, BOX, 16)
    assert hull[:8].all()  # x < 0: behind the camera


def test_full_masks_carve_nothing_and_bad_shapes_are_refused():
    cams, masks = _sphere_views(3, size=8)
    assert visual_hull(cams, torch.ones_like(masks), BOX, 8).all()
    with pytest.raises(ValueError, match=r"\(B, H, W\)"):
        visual_hull(cams, masks[:2], BOX, 8)
    with pytest.raises(ValueError, match="cameras are 8 x 8"):
        visual_hull(cams, masks[:, :4], BOX, 8)
    with pytest.raises(ValueError, match="resolution"):
        visual_hull(cams, masks, BOX, 0)


def test_box_of_cells():
    cells = torch.zeros(4, 4, 4, dtype=torch.bool)
    assert box_of_cells(cells, BOX[0], BOX[1]) is None
    cells[1, 2, 3] = True
    cells[2, 2, 0] = True
    lo, hi = box_of_cells(cells, BOX[0], BOX[1])  # cells of 0.5: x cells 1..2, y cell 2, z cells 0..3
    assert lo.tolist() == [-0.5, 0.0, -1.0] and hi.tolist() == [0.5, 0.5, 1.0]
    lo, hi = box_of_cells(cells, BOX[0], BOX[1], pad_cells=1.0)  # grown by a cell, kept inside the box
    assert lo.tolist() == [-1.0, -0.5, -1.0] and hi.tolist() == [1.0, 1.0, 1.0]


def test_distance_to_mask_is_scipys_exact_transform():
    from scipy.ndimage import distance_transform_edt

    gen = torch.Generator().manual_seed(0)
    for shape, p in (((37, 23), 0.02), ((16, 40), 0.3), ((9, 9), 0.0), ((5, 7), 1.0)):
        mask = torch.rand(shape, generator=gen) < p
        got = distance_to_mask(mask)
        if not mask.any():
            assert torch.isinf(got).all()
            continue
        want = torch.from_numpy(distance_transform_edt(~mask.numpy())).float()
        assert torch.allclose(got, want, atol=1e-5)
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        distance_to_mask(torch.ones(2, 2, 2, dtype=torch.bool))


def _rays_meeting_cells(cams, cells: torch.Tensor) -> torch.Tensor:
    """Reference for :func:`pixels_seeing_cells`: the slab test of every pixel-centre ray against every
    ``True`` cell's box, ``(B, H, W)`` bool."""
    from anerf.geometry import intersect_aabb

    res = cells.shape[0]
    cell = (BOX[1] - BOX[0]) / res
    rays = rays_from_cameras(cams)
    o, d = rays.origins.reshape(-1, 3), rays.directions.reshape(-1, 3)
    hit = torch.zeros(o.shape[0], dtype=torch.bool)
    for ijk in cells.nonzero().to(torch.float64):
        lo = BOX[0] + ijk * cell
        _, _, h = intersect_aabb(o, d, lo, lo + cell)
        hit |= h
    return hit.reshape(len(cams), cams.height, cams.width)


def test_pixels_seeing_cells_mark_every_ray_that_meets_a_cell_and_few_others():
    from anerf.geometry import pixels_seeing_cells

    cams, _ = _sphere_views(6, size=40)
    res = 10
    nearest, _ = _cell_distances(res)
    cells = nearest < RADIUS  # the cells the sphere touches
    seen = pixels_seeing_cells(cams, cells, BOX)
    exact = _rays_meeting_cells(cams, cells)
    assert seen.shape == exact.shape == (6, 40, 40) and seen.dtype == torch.bool
    assert not (exact & ~seen).any()  # conservative: no ray through a cell is left out
    assert 0 < exact.sum() <= seen.sum() < 1.5 * exact.sum()  # and tight: the bound adds a thin rim
    assert not seen.all()
    # one corner cell: its pixels only, a small part of each image
    one = torch.zeros(res, res, res, dtype=torch.bool)
    one[0, 0, 0] = True
    seen_one, exact_one = pixels_seeing_cells(cams, one, BOX), _rays_meeting_cells(cams, one)
    assert not (exact_one & ~seen_one).any() and seen_one.sum() < 0.1 * seen_one.numel()
    # no cell: no pixel; a camera inside a cell's bounding sphere sees through it everywhere
    assert not pixels_seeing_cells(cams, torch.zeros_like(one), BOX).any()
    inside = Cameras(Intrinsics.from_fov(0.7, 8, 8, dtype=torch.float64),
                     poses_looking_at(torch.tensor([[-0.9, -0.9, -0.9]], dtype=torch.float64)))
    assert pixels_seeing_cells(inside, one, BOX).all()
    with pytest.raises(ValueError, match="cells"):
        pixels_seeing_cells(cams, torch.zeros(4, 4, 5, dtype=torch.bool), BOX)
