"""Mesh extraction against closed forms: analytic density fields whose surfaces have known area and
volume, the opacity-0.5 level rule on a density jump, watertightness, chunking, vertex colours."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from anerf.eval.mesh_extraction import (
    DEFAULT_RESOLUTION,
    EmptyFieldError,
    density_grid,
    extract_mesh,
    lattice_shape,
    level_for_step,
)


def default_level(box_min, box_max, resolution=DEFAULT_RESOLUTION) -> float:
    _, spacing = lattice_shape(np.asarray(box_min), np.asarray(box_max), resolution)
    return level_for_step(float(spacing.min()))


def field_from_sdf(sdf, level: float, width: float):
    """A density equal to ``level`` on the zero set of ``sdf``, linear in it up to ``width`` outside
    (zero beyond): marching cubes interpolates such a field exactly along the normal."""
    def density(points: torch.Tensor) -> torch.Tensor:
        return (level * (1.0 - sdf(points) / width)).clamp_min(0.0)
    return density


def sphere_sdf(radius: float, centre=(0.0, 0.0, 0.0)):
    c = torch.tensor(centre)
    return lambda p: (p - c).norm(dim=-1) - radius


def box_sdf(half):
    h = torch.tensor(half)

    def sdf(p: torch.Tensor) -> torch.Tensor:
        q = p.abs() - h
        return q.clamp_min(0.0).norm(dim=-1) + q.max(dim=-1).values.clamp_max(0.0)
    return sdf


def relative_error(value: float, exact: float) -> float:
    return abs(value - exact) / exact


def test_level_is_the_density_of_half_opacity_over_one_step():
    for step in (0.5, 0.01, 1.0 / 256):
        sigma = level_for_step(step)
        assert 1.0 - math.exp(-sigma * step) == pytest.approx(0.5, abs=1e-12)
    with pytest.raises(ValueError):
        level_for_step(0.0)


def test_lattice_has_resolution_cells_on_the_longest_side_and_touches_the_faces():
    shape, spacing = lattice_shape(np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 2.1]), 64)
    assert shape[0] == 65
    assert spacing[0] == pytest.approx(2.0 / 64)
    for n, h, extent in zip(shape, spacing, (2.0, 0.5, 0.1)):
        assert (n - 1) * h == pytest.approx(extent)
        assert abs(h - 2.0 / 64) <= 0.5 * 2.0 / 64 + 1e-12


def test_sphere_area_and_volume_within_one_percent_at_the_default_resolution():
    radius, lo, hi = 0.8, [-1.0] * 3, [1.0] * 3
    level = default_level(lo, hi)
    mesh = extract_mesh(field_from_sdf(sphere_sdf(radius), level, 0.05), lo, hi)
    assert mesh.is_watertight
    assert mesh.euler_number == 2
    assert mesh.volume > 0  # outward-facing
    assert relative_error(mesh.area, 4 * math.pi * radius ** 2) < 0.01
    assert relative_error(mesh.volume, 4 / 3 * math.pi * radius ** 3) < 0.01
    radii = np.linalg.norm(mesh.vertices, axis=1)
    assert np.abs(radii - radius).max() < 1e-3


def test_box_area_and_volume_within_one_percent():
    half = (0.6, 0.4, 0.3)
    lo, hi = [-0.7, -0.5, -0.4], [0.7, 0.5, 0.4]
    level = default_level(lo, hi)
    mesh = extract_mesh(field_from_sdf(box_sdf(half), level, 0.05), lo, hi)
    a, b, c = (2 * x for x in half)
    assert mesh.is_watertight
    assert relative_error(mesh.area, 2 * (a * b + b * c + a * c)) < 0.01
    assert relative_error(mesh.volume, a * b * c) < 0.01
    np.testing.assert_allclose(mesh.bounds, [[-0.6, -0.4, -0.3], [0.6, 0.4, 0.3]], atol=1e-3)


def test_thin_plate_four_cells_thick_stays_closed_and_exact():
    half = (0.5, 0.5, 0.01)  # 0.02 thick = 4.3 cells of 1.2 / 256
    lo, hi = [-0.6, -0.6, -0.1], [0.6, 0.6, 0.1]
    level = default_level(lo, hi)
    mesh = extract_mesh(field_from_sdf(box_sdf(half), level, 0.01), lo, hi)
    a, b, c = (2 * x for x in half)
    assert mesh.is_watertight
    assert len(mesh.split(only_watertight=False)) == 1
    assert relative_error(mesh.area, 2 * (a * b + b * c + a * c)) < 0.01
    assert relative_error(mesh.volume, a * b * c) < 0.01


def test_density_jump_puts_the_surface_within_one_cell_outside_the_jump():
    """A solid of density 1e4 in empty space: a voxel step into it is opaque, so by the level rule the
    surface is at the jump, up to the one cell the lattice cannot resolve."""
    radius, lo, hi = 0.8, [-1.0] * 3, [1.0] * 3
    _, spacing = lattice_shape(np.array(lo), np.array(hi), DEFAULT_RESOLUTION)
    h = float(spacing.max())

    def solid(p: torch.Tensor) -> torch.Tensor:
        return torch.where(p.norm(dim=-1) < radius, torch.tensor(1e4), torch.tensor(0.0))

    mesh = extract_mesh(solid, lo, hi)
    radii = np.linalg.norm(mesh.vertices, axis=1)
    # each vertex lies level / 1e4 of an edge from its outside sample (radius >= R)
    assert radii.min() >= radius - level_for_step(h) / 1e4 * h
    assert radii.max() <= radius + math.sqrt(3) * h
    assert 4 / 3 * math.pi * radius ** 3 < mesh.volume < 4 / 3 * math.pi * (radius + h) ** 3
    assert mesh.is_watertight


def test_density_jump_below_the_level_is_empty_and_above_it_is_a_surface():
    lo, hi = [-1.0] * 3, [1.0] * 3
    level = default_level(lo, hi, 32)

    def cube(value: float):
        return lambda p: torch.where(p.abs().max(dim=-1).values < 0.5, torch.tensor(value), torch.tensor(0.0))

    with pytest.raises(EmptyFieldError, match="crosses the level"):
        extract_mesh(cube(0.99 * level), lo, hi, resolution=32)
    mesh = extract_mesh(cube(1.01 * level), lo, hi, resolution=32)
    assert mesh.is_watertight
    with pytest.raises(EmptyFieldError):
        extract_mesh(lambda p: torch.zeros(p.shape[0]), lo, hi, resolution=16)


def test_field_dense_at_the_box_face_closes_on_it():
    """A half-space cut by the box: the padding closes the mesh on the box's faces."""
    lo, hi = [-1.0] * 3, [1.0] * 3
    mesh = extract_mesh(lambda p: torch.where(p[:, 2] < 0.0, torch.tensor(1e3), torch.tensor(0.0)), lo, hi,
                        resolution=32)
    assert mesh.is_watertight
    np.testing.assert_allclose(mesh.bounds[0], [-1.0, -1.0, -1.0], atol=2.0 / 32 + 1e-6)
    assert mesh.bounds[1][2] == pytest.approx(0.0, abs=2.0 / 32 + 1e-6)


def test_chunking_gives_the_same_grid_and_mesh():
    lo, hi = [-1.0, -0.8, -0.6], [1.0, 0.8, 0.6]
    level = default_level(lo, hi, 48)
    density = field_from_sdf(sphere_sdf(0.5, (0.1, 0.0, 0.0)), level, 0.1)
    whole, spacing = density_grid(density, lo, hi, 48, chunk=10 ** 8)
    pieces, spacing_pieces = density_grid(density, lo, hi, 48, chunk=997)
    assert whole.shape == (49, 39, 30)  # 48, round(38.4), round(28.8) cells
    np.testing.assert_array_equal(whole, pieces)
    np.testing.assert_array_equal(spacing, spacing_pieces)
    # sample (i, j, k) lies at box_min + (i, j, k) * spacing
    point = torch.tensor([[lo[0] + 7 * spacing[0], lo[1] + 3 * spacing[1], lo[2] + 20 * spacing[2]]], dtype=torch.float32)
    assert whole[7, 3, 20] == pytest.approx(float(density(point)[0]), rel=1e-6)
    a = extract_mesh(density, lo, hi, 48, chunk=10 ** 8)
    b = extract_mesh(density, lo, hi, 48, chunk=997)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)


def test_vertex_colours_are_seen_from_outside_along_the_normal():
    """A view-dependent colour ``0.5 - 0.5 d`` reads ``0.5 + 0.5 n`` when the view direction is the
    inward normal; a colour that is red where there is density and blue in the empty space around it
    reads red, though the short ray that looks at each vertex starts in the blue."""
    radius, lo, hi = 0.6, [-1.0] * 3, [1.0] * 3
    level = default_level(lo, hi, 64)
    density = field_from_sdf(sphere_sdf(radius), level, 0.1)
    mesh = extract_mesh(density, lo, hi, 64, colour_fn=lambda p, d: 0.5 - 0.5 * d)
    rgb = mesh.visual.vertex_colors[:, :3].astype(np.float64) / 255.0
    expected = 0.5 + 0.5 * mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    assert np.abs(rgb - expected).max() < 0.03

    solid = field_from_sdf(sphere_sdf(radius), level, 0.02)  # zero beyond radius + 0.02

    def inside_red(p: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        red = (p.norm(dim=-1, keepdim=True) < radius + 0.02).float()
        return torch.cat([red, torch.zeros_like(red), 1.0 - red], dim=-1)

    mesh = extract_mesh(solid, lo, hi, 64, colour_fn=inside_red)
    rgb = mesh.visual.vertex_colors[:, :3].astype(np.float64) / 255.0
    assert np.median(rgb[:, 0]) > 0.9
    assert rgb[:, 0].mean() > 0.8


def test_largest_component_and_face_budget():
    lo, hi = [-1.0] * 3, [1.0] * 3
    level = default_level(lo, hi, 64)
    big, small = sphere_sdf(0.45, (-0.4, 0.0, 0.0)), sphere_sdf(0.2, (0.6, 0.0, 0.0))
    density = field_from_sdf(lambda p: torch.minimum(big(p), small(p)), level, 0.05)
    both = extract_mesh(density, lo, hi, 64)
    assert len(both.split(only_watertight=False)) == 2
    one = extract_mesh(density, lo, hi, 64, largest_component=True)
    assert len(one.split(only_watertight=False)) == 1
    assert relative_error(one.volume, 4 / 3 * math.pi * 0.45 ** 3) < 0.02
    reduced = extract_mesh(density, lo, hi, 64, largest_component=True, face_budget=2000,
                           colour_fn=lambda p, d: torch.full_like(p, 0.25))
    assert 1000 < len(reduced.faces) <= 2000 < len(one.faces)
    assert relative_error(reduced.volume, one.volume) < 0.02
    assert len(reduced.visual.vertex_colors) == len(reduced.vertices)
    np.testing.assert_array_equal(reduced.visual.vertex_colors[:, :3], np.full((len(reduced.vertices), 3), 64))
