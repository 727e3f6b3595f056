"""Grids in NDC (forward-facing scenes): the NDC frustum is a box, so the occupancy grid and
packed marching of bounded scenes apply there. Checked against the MLP route through NDC --
dense stratified samples over ``t in [0, 1]`` (:func:`anerf.models.rendering.volume_renderer.render_rays` without
occupancy) -- on fixed fields: same image within 1e-5, and an occupancy grid updated from the
field skips the empty NDC space (fewer field evaluations, same image)."""

from __future__ import annotations

import pytest
import torch

from anerf.geometry import Intrinsics, look_at, ndc_box, ndc_rays, rays_from_intrinsics
from anerf.models.fields.grid_field import GridField
from anerf.models.rendering.occupancy import OccupancyGrid
from anerf.models.rendering.volume_renderer import RenderSettings, render_rays

KEYS = ("rgb", "depth", "opacity")


def _ndc_scene(w: int = 20, h: int = 15, views: int = 3, seed: int = 0):
    """NDC rays ``(R, 3)`` of a few forward-facing cameras near the identity (as after LLFF recentring)."""
    f = 18.0
    intr = Intrinsics(torch.tensor([f]), torch.tensor([f]), torch.tensor([(w - 1) / 2]),
                      torch.tensor([(h - 1) / 2]), w, h)
    g = torch.Generator().manual_seed(seed)
    eye = torch.randn(views, 3, generator=g) * 0.15
    c2w = look_at(eye, eye + torch.tensor([0.05, -0.02, 1.0]), up=(0.0, -1.0, 0.0))
    nd = ndc_rays(rays_from_intrinsics(intr, c2w), intr, near=1.0)
    o, d = nd.origins.reshape(-1, 3), nd.directions.reshape(-1, 3)
    return o, d, torch.zeros(o.shape[0]), torch.ones(o.shape[0])


class BlobField(torch.nn.Module):
    """Two Gaussian blobs of density in NDC space (nothing near the near plane or at infinity);
    colour a smooth function of position and view direction."""

    centers = torch.tensor([[0.1, -0.05, -0.2], [-0.3, 0.2, 0.3]])

    def density(self, x):
        d2 = ((x[..., None, :] - self.centers) ** 2 / torch.tensor([0.05, 0.05, 0.02]) ** 2).sum(-1)
        return (40.0 * torch.exp(-0.5 * d2)).sum(-1)

    def forward(self, x, d=None, z_shape=None, z_app=None):
        rgb = torch.sigmoid(torch.stack([3 * x[..., 0], 2 * x[..., 1] + x[..., 2], -x[..., 2]], -1)
                            + 0.3 * d / d.norm(dim=-1, keepdim=True))
        return self.density(x), rgb


class WindowedGrid(torch.nn.Module):
    """A grid field over the NDC box with random (large) features; density zero beyond NDC z = 0.8,
    so that the last interval of a ray (which the two routes end differently) holds nothing."""

    def __init__(self, box):
        super().__init__()
        torch.manual_seed(0)
        self.grid = GridField(box[0].tolist(), box[1].tolist(), num_levels=4, base_resolution=4,
                              finest_resolution=24, log2_table_size=12, init_scale=1.0, view_dependent=True,
                              density_bias=0.0, generator=torch.Generator().manual_seed(1))

    def density(self, x):
        return self.grid.density(x) * (x[..., 2] < 0.8)

    def forward(self, x, d=None, z_shape=None, z_app=None):
        sigma, rgb = self.grid(x, d)
        return sigma * (x[..., 2] < 0.8), rgb


def _routes(field, o, d, near, far, samples: int, occupancy: OccupancyGrid):
    dense = render_rays(field, o, d, near, far, RenderSettings(num_samples=samples, perturb=False, unbounded=False))
    packed = render_rays(field, o, d, near, far,
                         RenderSettings(perturb=False, occupancy=True, packed=True, step_size=1.0 / samples,
                                        early_stop_eps=0.0),
                         occupancy=occupancy, training=False)
    return dense, packed


@pytest.mark.parametrize("make_field", [lambda box: BlobField(), WindowedGrid], ids=["blobs", "grid"])
def test_ndc_grid_route_renders_the_mlp_route_image(make_field):
    o, d, near, far = _ndc_scene()
    box = ndc_box(o, d)
    field = make_field(box)
    occ = OccupancyGrid(box[0], box[1], resolution=16)
    occ.binaries.fill_(True)  # nothing skipped: the two routes take the same samples
    with torch.no_grad():
        dense, packed = _routes(field, o, d, near, far, 96, occ)
    assert float(dense["opacity"].max()) > 0.5  # the fields put something in view
    for k in KEYS:
        torch.testing.assert_close(packed[k], dense[k], rtol=0, atol=1e-5, msg=k)
    assert float(packed["samples_evaluated"]) == float(dense["samples_evaluated"]) == o.shape[0] * 96


def test_occupancy_in_ndc_skips_empty_cells_and_keeps_the_image():
    o, d, near, far = _ndc_scene()
    box = ndc_box(o, d)
    field = BlobField()
    occ = OccupancyGrid(box[0], box[1], resolution=32, threshold=1e-3, warmup_steps=1)
    occ.dilation = 1  # one random point per cell can miss a blob's edge; one cell of margin holds it
    step = 1.0 / 128
    occ.update(lambda x: field.density(x) * step, step=0, update_every=1)
    frac = occ.fraction_occupied()
    assert 0.0 < frac < 0.05  # two small blobs in the whole frustum
    centers = occ.cell_centers()
    near_plane = centers[..., 2] < -0.6  # NDC z in [-1, -0.6]: empty in the field
    assert not occ.binaries[near_plane].any()
    assert occ.occupied(BlobField.centers).all()
    full = OccupancyGrid(box[0], box[1], resolution=32)
    full.binaries.fill_(True)
    with torch.no_grad():
        dense, _ = _routes(field, o, d, near, far, 128, full)
        _, skipped = _routes(field, o, d, near, far, 128, occ)
    for k in ("rgb", "opacity"):
        torch.testing.assert_close(skipped[k], dense[k], rtol=0, atol=1e-5, msg=k)
    assert float(skipped["samples_evaluated"]) < 0.1 * float(dense["samples_evaluated"])
