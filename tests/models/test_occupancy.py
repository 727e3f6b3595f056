"""OccupancyGrid: EMA update, lookup, checkpoints, dilation and marching on an analytic sphere."""

from __future__ import annotations

import io
import math

import pytest
import torch

from anerf.geometry.bounds import intersect_aabb
from anerf.models.rendering.occupancy import OccupancyGrid

RADIUS = 0.3
RES = 32
CELL = 2.0 / RES
HALF_DIAG = math.sqrt(3.0) * CELL / 2


def sphere_density(center=(0.0, 0.0, 0.0), radius: float = RADIUS, value: float = 100.0):
    c = torch.tensor(center)

    def fn(x: torch.Tensor) -> torch.Tensor:
        return torch.where((x - c).norm(dim=-1) < radius, value, 0.0)

    return fn


def warmed_grid(seed: int = 0, updates: int = 30, **kwargs) -> OccupancyGrid:
    grid = OccupancyGrid(resolution=RES, **kwargs)
    gen = torch.Generator().manual_seed(seed)
    for step in range(updates):
        grid.update(sphere_density(), step, generator=gen, update_every=1)
    return grid


@pytest.fixture(scope="module")
def grid() -> OccupancyGrid:
    return warmed_grid()


def test_buffers_and_shapes():
    g = OccupancyGrid(resolution=8)
    sd = g.state_dict()
    assert set(sd) == {"aabb_min", "aabb_max", "density_ema", "occupied", "prior"}
    assert sd["density_ema"].dtype == torch.float32 and sd["density_ema"].shape == (8, 8, 8)
    assert sd["occupied"].dtype == torch.bool and sd["occupied"].shape == (8, 8, 8)
    assert g.binaries.data_ptr() == sd["occupied"].data_ptr()
    assert callable(g.occupied) and g.fraction_occupied() == 0.0
    with pytest.raises(ValueError):
        OccupancyGrid(aabb_min=(0, 0, 0), aabb_max=(1, 0, 1))


def test_warmup_occupies_exactly_the_cells_meeting_the_sphere(grid):
    dist = grid.cell_centers().norm(dim=-1)
    occ = grid.binaries
    # Every cell whose centre is inside is occupied; an occupied cell must intersect the sphere.
    assert occ[dist < RADIUS].all()
    assert not occ[dist > RADIUS + HALF_DIAG + 1e-6].any()
    sphere_fraction = (4 / 3 * math.pi * RADIUS**3) / 8.0
    ratio = grid.fraction_occupied() / sphere_fraction
    assert 1.0 <= ratio <= 2.0, ratio


def test_point_lookup(grid):
    inside = torch.tensor([[0.0, 0.0, 0.0], [0.1, -0.1, 0.05]])
    empty = torch.tensor([[0.8, 0.8, 0.8], [-0.9, 0.0, 0.0]])
    outside = torch.tensor([[1.5, 0.0, 0.0], [0.0, -1.01, 0.0], [float("nan"), 0.0, 0.0]])
    assert grid.occupied(inside).all()
    assert not grid.occupied(empty).any()
    assert not grid.occupied(outside).any()
    # Arbitrary leading shapes; the closed box puts aabb_max in the last cell.
    assert grid.occupied(torch.zeros(2, 3, 3)).shape == (2, 3)
    g = OccupancyGrid(resolution=4)
    g.binaries[-1, -1, -1] = True
    assert g.occupied(torch.tensor([[1.0, 1.0, 1.0]])).item()


def test_update_every_and_warmup_then_partial_updates():
    g = OccupancyGrid(resolution=8, warmup_steps=4)
    calls: list[int] = []

    def fn(x):
        calls.append(x.shape[0])
        return sphere_density(radius=0.5)(x)

    for step in range(1, 8):
        g.update(fn, step, update_every=4)
    assert calls == [8**3 // 4]  # only step 4; past warm-up and nothing occupied: a random quarter
    calls.clear()
    g2 = OccupancyGrid(resolution=8, warmup_steps=100)
    g2.update(fn, 0)
    occupied_before = int(g2.binaries.sum())
    g2.warmup_steps = 0
    g2.update(fn, 16, generator=torch.Generator().manual_seed(1))
    assert calls[0] == 8**3
    assert occupied_before <= calls[1] <= occupied_before + 8**3 // 4
    # Chunked evaluation gives the same result.
    a, b = OccupancyGrid(resolution=8), OccupancyGrid(resolution=8)
    b.chunk_size = 37
    a.update(sphere_density(), 0, torch.Generator().manual_seed(3))
    b.update(sphere_density(), 0, torch.Generator().manual_seed(3))
    assert torch.equal(a.density_ema, b.density_ema)


def test_state_dict_round_trip(grid):
    buf = io.BytesIO()
    torch.save(grid.state_dict(), buf)
    buf.seek(0)
    loaded = OccupancyGrid(resolution=RES)
    loaded.load_state_dict(torch.load(buf))
    assert torch.equal(loaded.binaries, grid.binaries)
    assert torch.equal(loaded.density_ema, grid.density_ema)
    pts = torch.rand(100, 3) * 2 - 1
    assert torch.equal(loaded.occupied(pts), grid.occupied(pts))
    assigned = OccupancyGrid(resolution=RES)
    assigned.load_state_dict(grid.state_dict(), assign=True)
    assert torch.equal(assigned.binaries, grid.binaries) and callable(assigned.occupied)
    moved = loaded.to(torch.float64)  # float buffers convert, the bool grid stays bool
    assert moved.density_ema.dtype == torch.float64 and moved.binaries.dtype == torch.bool


def test_ema_forgets_cells_whose_density_vanished():
    # Sphere A at the origin, then only sphere B elsewhere: B keeps the mean above threshold,
    # so A's cells drop once 100 * decay**n <= threshold; they are re-evaluated every update
    # because they are occupied.
    decay, thr = 0.8, 0.01
    g = warmed_grid(updates=10, ema_decay=decay, threshold=thr, warmup_steps=10)
    a_cells = g.binaries.clone()
    moved = sphere_density(center=(0.6, 0.6, 0.6), radius=0.25)
    gen = torch.Generator().manual_seed(5)
    needed = math.ceil(math.log(thr / 100.0) / math.log(decay))  # 42
    step = 10
    for _ in range(needed // 2):
        g.update(moved, step, gen, update_every=1)
        step += 1
    assert g.binaries[a_cells].all()  # EMA memory: still occupied half way
    for _ in range(needed - needed // 2):
        g.update(moved, step, gen, update_every=1)
        step += 1
    b_centres = (g.cell_centers() - torch.tensor([0.6, 0.6, 0.6])).norm(dim=-1)
    a_only = a_cells & (b_centres > 0.25 + HALF_DIAG + 1e-6)
    assert a_only.sum() > 100 and not g.binaries[a_only].any()
    assert g.binaries[b_centres < 0.25].all()


def test_dilate():
    g = OccupancyGrid(resolution=8)
    g.binaries[4, 4, 4] = True
    g.dilate()
    assert int(g.binaries.sum()) == 27 and g.binaries[3:6, 3:6, 3:6].all()
    g2 = OccupancyGrid(resolution=RES)
    g2.dilation = 1
    g2.update(sphere_density(), 0, torch.Generator().manual_seed(0))
    g3 = OccupancyGrid(resolution=RES)
    g3.update(sphere_density(), 0, torch.Generator().manual_seed(0))
    assert (g2.binaries >= g3.binaries).all() and g2.binaries.sum() > g3.binaries.sum()


def camera_rays(n: int = 24, distance: float = 3.0):
    """A pinhole fan from (0, 0, -distance) looking +z covering the box face."""
    s = torch.linspace(-1.2, 1.2, n)
    gx, gy = torch.meshgrid(s, s, indexing="ij")
    target = torch.stack((gx, gy, torch.zeros_like(gx)), dim=-1).reshape(-1, 3)
    origins = torch.tensor([0.0, 0.0, -distance]).expand_as(target).clone()
    dirs = torch.nn.functional.normalize(target - origins, dim=-1)
    return origins, dirs


def test_march_keeps_samples_near_the_sphere_and_skips_the_rest(grid):
    origins, dirs = camera_rays()
    near = torch.full((origins.shape[0],), 0.5)
    far = torch.full((origins.shape[0],), 10.0)
    step = 0.01
    t, mask = grid.march(origins, dirs, near, far, step)
    assert t.shape == mask.shape and t.shape[0] == origins.shape[0]
    assert torch.isfinite(t).all() and (t.diff(dim=-1) > 0).all()
    assert torch.allclose(t.diff(dim=-1), torch.full_like(t[:, 1:], step), atol=1e-5)
    t_in, t_out, hit = intersect_aabb(origins, dirs)
    assert t.shape[1] == math.ceil(float((t_out - t_in)[hit].max()) / step)  # S = ceil(max extent / step)

    pts = origins[:, None] + t[..., None] * dirs[:, None]
    r = pts.norm(dim=-1)
    kept = ~mask
    # Kept samples lie in occupied cells, i.e. within one cell diagonal of the sphere ...
    assert (r[kept] <= RADIUS + 2 * HALF_DIAG + 1e-5).all()
    # ... and no sample inside the sphere is skipped.
    assert kept[r < RADIUS].all() and kept.sum() > 0
    # Compare with plain uniform marching of the same rays through the box (~55x here).
    in_box = hit[:, None] & (t >= t_in[:, None]) & (t <= t_out[:, None])
    ratio = in_box.sum().item() / kept.sum().item()
    assert ratio > 10, ratio
    stats = grid.sample_stats(mask)
    assert stats["kept"] == kept.sum().item()
    assert torch.equal(grid.samples_per_ray(mask), kept.sum(-1))


def test_march_respects_far_and_misses():
    g = warmed_grid(updates=3)
    origins = torch.tensor([[0.0, 0.0, -3.0], [0.0, 0.0, -3.0], [5.0, 5.0, -3.0], [0.0, 0.0, -3.0]])
    dirs = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    near = torch.full((4,), 0.1)
    far = torch.tensor([10.0, 3.0, 10.0, 10.0])  # ray 1 stops at the sphere's centre
    t, mask = g.march(origins, dirs, near, far, 0.02, max_samples=500)
    assert t.shape[1] <= 500 and torch.isfinite(t).all()
    assert (~mask[0]).any()
    assert not (~mask[1] & (t[1] > 3.0)).any() and (~mask[1]).sum() < (~mask[0]).sum()
    assert mask[2].all() and mask[3].all()  # misses the box / points away from it
    # All rays miss: still one (masked) sample per ray.
    t, mask = g.march(origins[2:3], dirs[2:3], near[:1], far[:1], 0.02)
    assert t.shape == (1, 1) and mask.all()
    t, _ = g.march(origins, dirs, near, far, 0.02, max_samples=10)
    assert t.shape == (4, 10)


def test_determinism_with_seeded_generator():
    a = warmed_grid(seed=7, updates=2, warmup_steps=1)
    b = warmed_grid(seed=7, updates=2, warmup_steps=1)
    c = warmed_grid(seed=8, updates=2, warmup_steps=1)
    assert torch.equal(a.density_ema, b.density_ema) and torch.equal(a.binaries, b.binaries)
    assert not torch.equal(a.density_ema, c.density_ema) or not torch.equal(a.binaries, c.binaries)
    origins, dirs = camera_rays(8)
    near, far = torch.zeros(64), torch.full((64,), 10.0)
    t1, m1 = a.march(origins, dirs, near, far, 0.05, stratified=True, generator=torch.Generator().manual_seed(0))
    t2, m2 = a.march(origins, dirs, near, far, 0.05, stratified=True, generator=torch.Generator().manual_seed(0))
    t3, _ = a.march(origins, dirs, near, far, 0.05, stratified=True, generator=torch.Generator().manual_seed(1))
    assert torch.equal(t1, t2) and torch.equal(m1, m2) and not torch.equal(t1, t3)


def test_prior_limits_the_cells_evaluated_and_occupied():
    g = OccupancyGrid(resolution=8, warmup_steps=2)
    prior = torch.zeros(8, 8, 8, dtype=torch.bool)
    prior[2:6, 1:7, 3:5] = True  # 48 cells
    g.restrict(prior)
    seen = []

    def dense_everywhere(x):
        seen.append(x.clone())
        return torch.full(x.shape[:1], 5.0)

    g.update(dense_everywhere, 0, update_every=1)  # warm-up: exactly the prior's cells, one point each
    pts = torch.cat(seen)
    assert pts.shape[0] == 48
    flat, inside = g._flat_index(pts)
    assert inside.all() and prior.reshape(-1)[flat].all()
    assert torch.equal(g.binaries, prior)  # dense everywhere: occupied = the prior, nothing outside it
    seen.clear()
    g.dilation = 1
    g.update(dense_everywhere, 4, generator=torch.Generator().manual_seed(0), update_every=1)  # after warm-up
    flat, _ = g._flat_index(torch.cat(seen))
    assert prior.reshape(-1)[flat].all() and flat.unique().numel() == 48  # occupied cells + a random quarter
    assert torch.equal(g.binaries, prior)  # dilation does not leave the prior
    # the threshold is the mean over the prior's cells: one dense cell among them stays occupied
    g2 = OccupancyGrid(resolution=8, warmup_steps=10)
    g2.restrict(prior)
    g2.update(lambda x: (x[:, 0] > 0.2).float() * (x[:, 1] > 0.4).float() * 1e-3, 0, update_every=1)
    assert g2.binaries.any() and not g2.binaries[~prior].any()
    with pytest.raises(ValueError, match="cells must be"):
        g.restrict(torch.ones(4, 4, 4, dtype=torch.bool))


def test_checkpoint_without_prior_loads_as_all_cells():
    g = OccupancyGrid(resolution=4)
    g.restrict(torch.zeros(4, 4, 4, dtype=torch.bool))
    old = {k: v for k, v in OccupancyGrid(resolution=4).state_dict().items() if k != "prior"}
    g.load_state_dict(old)
    assert g.prior.all()
    saved = OccupancyGrid(resolution=4)
    saved.restrict(torch.arange(64).reshape(4, 4, 4) % 3 == 0)
    g.load_state_dict(saved.state_dict())
    assert torch.equal(g.prior, saved.prior)


def test_random_points_in_prior_cover_its_cells_only():
    g = OccupancyGrid((-1.0, 0.0, 2.0), (1.0, 4.0, 3.0), resolution=8)
    prior = torch.zeros(8, 8, 8, dtype=torch.bool)
    prior[2:6, 1:7, 3:5] = True  # 48 cells
    g.restrict(prior)
    assert g.prior_fraction() == pytest.approx(48 / 512)
    pts = g.random_points_in_prior(20000, torch.Generator().manual_seed(0))
    flat, inside = g._flat_index(pts)
    assert pts.shape == (20000, 3) and inside.all() and prior.reshape(-1)[flat].all()
    counts = torch.bincount(flat, minlength=512)[prior.reshape(-1)]
    assert counts.min() > 300 and counts.max() < 550  # every cell, about 20000 / 48 = 417 each
    # uniform inside a cell: the mean position in the cell is its centre
    frac = (pts - g.aabb_min) / g.cell_size - g._cell_coords(flat).float()
    torch.testing.assert_close(frac.mean(0), torch.full((3,), 0.5), atol=0.01, rtol=0)
    # a narrower prior (restrict) and a loaded one (a new tensor) are followed, not the cached cells
    narrow = torch.zeros(8, 8, 8, dtype=torch.bool)
    narrow[3, 2, 4] = True
    g.restrict(narrow)
    flat, _ = g._flat_index(g.random_points_in_prior(100))
    assert bool((flat == (3 * 8 + 2) * 8 + 4).all())
    other = OccupancyGrid((-1.0, 0.0, 2.0), (1.0, 4.0, 3.0), resolution=8)
    other.restrict(prior)
    g.load_state_dict(other.state_dict(), assign=True)
    flat, _ = g._flat_index(g.random_points_in_prior(1000))
    assert prior.reshape(-1)[flat].all() and flat.unique().numel() > 40
    g.restrict(torch.zeros(8, 8, 8, dtype=torch.bool))
    with pytest.raises(ValueError, match="prior allows no cell"):
        g.random_points_in_prior(10)
