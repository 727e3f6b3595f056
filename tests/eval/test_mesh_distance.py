"""Chamfer distance and F-score of extracted meshes against their source (eval/mesh_distance), against
closed forms: two concentric spheres are everywhere the difference of their radii apart, and a point's
nearest neighbour among n uniform points on an area A lies at a mean distance of 0.5 sqrt(A / n) (2D
Poisson), with a mean square of A / (pi n)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from anerf.eval.mesh_distance import chamfer_distance, compare_meshes, fscore, surface_points


def test_concentric_spheres_are_their_radii_apart():
    inner, outer = trimesh.creation.icosphere(5, radius=1.0), trimesh.creation.icosphere(5, radius=1.03)
    n = 100_000
    rep = compare_meshes(outer, inner, n=n)
    diagonal = 2 * np.sqrt(3)  # the unit sphere's box
    assert rep["diagonal"] == pytest.approx(diagonal, rel=1e-3)
    # every point of one is 0.03 from the other's surface; the nearest *sample* is farther by the spacing:
    # E sqrt(0.03^2 + r^2) <= sqrt(0.03^2 + A / (pi n))
    spacing_sq = 4 * math.pi * 1.03**2 / (math.pi * n)
    assert 0.03 / diagonal < rep["chamfer"] <= math.sqrt(0.03**2 + spacing_sq) / diagonal * 1.005
    near, far = rep["fscore"]["0.01"], rep["fscore"]["0.02"]  # 0.0346 and 0.0693 world units: both > 0.03
    assert near["fscore"] > 0.99 and far["fscore"] == 1.0
    tight = fscore(surface_points(outer, 5000) / diagonal, surface_points(inner, 5000, 1) / diagonal, 0.02 / diagonal)
    assert tight["fscore"] == 0.0  # closer than the gap: nothing matches


def test_a_mesh_against_itself_is_at_the_sampling_distance():
    mesh = trimesh.creation.box((1.0, 2.0, 0.5))
    n = 50_000
    a, b = surface_points(mesh, n, 0), surface_points(mesh, n, 1)
    assert chamfer_distance(a, b) == pytest.approx(0.5 * math.sqrt(mesh.area / n), rel=0.05)
    assert fscore(a, b, 0.02)["fscore"] > 0.99
    assert np.array_equal(surface_points(mesh, 100, 7), surface_points(mesh, 100, 7))  # seeded
    with pytest.raises(ValueError):
        surface_points(trimesh.Trimesh(np.zeros((3, 3)), np.zeros((0, 3), int)), 10)
