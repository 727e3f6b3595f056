"""Shape metrics by Chamfer distance: surface sampling, normalisation, the Chamfer matrix, COV / MMD / 1-NNA."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from anerf.eval.shape_metrics import (ShapeError, chamfer_matrix, compare_shape_sets, directed_chamfer_matrices,
                                      normalise_points,
                                      real_reference, sample_surface_points, set_metrics, shape_point_clouds)


def _square_two_triangles() -> trimesh.Trimesh:
    return trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False)


def _square_fan(k: int = 48) -> trimesh.Trimesh:
    """The unit square as ``k`` slivers fanned from the corner (0, 0) to the edge x = 1 (uneven: areas 1 to
    over 100) plus one big triangle above the diagonal: half the area, 1 of the ``k + 1`` faces (per-face
    uniform sampling would put almost every point below the diagonal)."""
    t = np.linspace(0.0, 1.0, k + 1) ** 3
    verts = np.array([[0.0, 0.0, 0.0]] + [[1.0, v, 0.0] for v in t] + [[0.0, 1.0, 0.0]])
    faces = [[0, i, i + 1] for i in range(1, k + 1)] + [[0, k + 1, k + 2]]
    return trimesh.Trimesh(verts, faces, process=False)


def _brute_chamfer(a: np.ndarray, b: np.ndarray) -> float:
    d = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    return float(d.min(1).mean() + d.min(0).mean())


def _random_boxes(n: int, seed: int) -> list[trimesh.Trimesh]:
    rng = np.random.default_rng(seed)
    return [trimesh.creation.box(extents=rng.uniform(0.2, 1.0, 3)) for _ in range(n)]


def test_points_lie_on_the_surface_uniformly_by_area():
    box = trimesh.creation.box(extents=(2.0, 1.0, 0.5))
    p = sample_surface_points(box, 4096, torch.Generator().manual_seed(0)).double().numpy()
    assert p.shape == (4096, 3)
    # on the surface: one coordinate at its half-extent
    on_face = np.isclose(np.abs(p), [1.0, 0.5, 0.25], atol=1e-6).any(1)
    assert on_face.all()
    # the share of points on the two 2 x 1 faces is their share of the area (4 / 7), within 4 sigma
    share = np.isclose(np.abs(p[:, 2]), 0.25, atol=1e-6).mean()
    assert abs(share - 4 / 7) < 4 * np.sqrt((4 / 7) * (3 / 7) / 4096)
    # seeded: the same generator seed gives the same points
    again = sample_surface_points(box, 4096, torch.Generator().manual_seed(0)).double().numpy()
    assert np.array_equal(p, again)


def test_sampling_does_not_depend_on_the_triangulation():
    two, fan = _square_two_triangles(), _square_fan()
    areas = fan.area_faces
    assert areas.max() / areas.min() > 100 and np.isclose(areas.sum(), 1.0)  # it would bias a bad sampler
    n, sigma = 2048, np.sqrt(0.25 / 2048)
    for mesh in (two, fan):
        p = sample_surface_points(mesh, n, torch.Generator().manual_seed(1)).numpy()
        assert abs((p[:, 1] < p[:, 0]).mean() - 0.5) < 4 * sigma  # below the diagonal: half the area
        assert np.allclose(p.mean(0)[:2], 0.5, atol=4 * np.sqrt(1 / 12 / n))
    # Chamfer between the two triangulations is that between two samples of one (~0, the sampling noise)
    a = [shape_point_clouds([two], n, seed=s)[0] for s in range(3)]
    b = [shape_point_clouds([fan], n, seed=s + 10)[0] for s in range(3)]
    same = chamfer_matrix(torch.stack(a)).triu(1)
    same = same[same > 0].mean()
    cross = chamfer_matrix(torch.stack(a), torch.stack(b)).mean()
    assert float(cross) < 1.15 * float(same) and float(cross) < 2e-3
    # the test has power: a per-face uniform sampler on the fan crowds the corner
    rng = np.random.default_rng(0)
    tri = fan.triangles[rng.integers(0, len(fan.faces), n)]
    uv = rng.random((n, 2))
    uv[uv.sum(1) > 1] = 1 - uv[uv.sum(1) > 1]
    biased = tri[:, 0] + uv[:, :1] * (tri[:, 1] - tri[:, 0]) + uv[:, 1:] * (tri[:, 2] - tri[:, 0])
    assert abs((biased[:, 1] < biased[:, 0]).mean() - 0.5) > 20 * sigma


def test_normalisation_centres_the_box_and_scales_its_diagonal_to_one():
    box = trimesh.creation.box(extents=(3.0, 4.0, 12.0))  # diagonal 13
    moved = box.copy()
    moved.apply_transform(trimesh.transformations.compose_matrix(scale=[2.5] * 3, translate=[5.0, -3.0, 7.0]))
    a = shape_point_clouds([box], 1024, seed=0)[0]
    b = shape_point_clouds([moved], 1024, seed=0)[0]
    assert torch.allclose(a, b, atol=1e-6)  # the same draws, the same normalised points
    assert torch.allclose(a.abs().amax(0), torch.tensor([3.0, 4.0, 12.0]) / 26.0, atol=1e-6)
    with pytest.raises(ShapeError, match="no faces"):
        sample_surface_points(trimesh.Trimesh(np.zeros((3, 3)), np.zeros((0, 3), int)))
    with pytest.raises(ShapeError, match="no surface area"):
        sample_surface_points(trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False))
    with pytest.raises(ShapeError, match="zero extent"):
        normalise_points(torch.zeros(2, 3), trimesh.Trimesh(np.zeros((3, 3)), [[0, 1, 2]], process=False))


@pytest.mark.parametrize("method", ["torch", "kdtree"])
def test_chamfer_matrix_against_brute_force(method):
    g = torch.Generator().manual_seed(0)
    a, b = torch.rand(5, 300, 3, generator=g), torch.rand(4, 257, 3, generator=g)
    d = chamfer_matrix(a, b, method=method)
    ref = np.array([[_brute_chamfer(x.double().numpy(), y.double().numpy()) for y in b] for x in a])
    assert d.shape == (5, 4) and np.allclose(d.numpy(), ref, rtol=1e-4)
    self_d = chamfer_matrix(a, method=method)
    assert torch.equal(self_d.diagonal(), torch.zeros(5)) and torch.allclose(self_d, self_d.T)
    assert np.isclose(float(self_d[0, 1]), _brute_chamfer(a[0].double().numpy(), a[1].double().numpy()), rtol=1e-4)


def test_chamfer_of_two_single_points_is_twice_their_squared_distance():
    a = torch.tensor([[[0.0, 0.0, 0.0]]])
    b = torch.tensor([[[0.3, 0.4, 0.0]]])
    for method in ("torch", "kdtree"):
        assert np.isclose(float(chamfer_matrix(a, b, method=method)), 2 * 0.25, rtol=1e-6)


def test_a_set_against_itself():
    clouds = shape_point_clouds(_random_boxes(12, 0), 512, seed=0)
    res = compare_shape_sets(clouds, clouds.clone())
    assert res["cov"] == 1.0 and res["mmd"] == 0.0
    assert res["nna"] == 0.0  # every shape's nearest is its own copy in the other set: copies, not new shapes
    assert res["n_generated"] == res["n_real"] == 12 and res["n_real_half"] == 6 and res["chamfer_seconds"] >= 0


def test_a_shifted_copy_has_the_known_chamfer():
    """Flat shapes in the plane z = 0 and the same points lifted by ``h``: each point's nearest neighbour in the
    other cloud is its own copy (every other point is at least as far in z and further in x, y), so
    ``CD = 2 h^2`` exactly; the shapes differ far more than that, so each copy is the nearest generated shape."""
    rng = np.random.default_rng(0)
    shapes = []
    for k in range(8):  # rectangles of distinct aspect ratios
        w = 0.2 + 0.1 * k
        pts = rng.random((512, 2)) * [w, 1.0]
        shapes.append(np.concatenate([pts, np.zeros((512, 1))], 1))
    real = torch.tensor(np.stack(shapes), dtype=torch.float32)
    h = 0.01
    fake = real + torch.tensor([0.0, 0.0, h])
    d = chamfer_matrix(fake, real)
    assert torch.allclose(d.diagonal(), torch.full((8,), 2 * h * h, dtype=torch.float64), rtol=1e-3)
    res = compare_shape_sets(fake, real)
    assert res["cov"] == 1.0 and np.isclose(res["mmd"], 2 * h * h, rtol=1e-3) and res["nna"] == 0.0


def test_spheres_against_chairs_are_poor_on_every_metric():
    from anerf.data.meshes import procedural_chair

    chairs = [procedural_chair(s)[0] for s in range(16)]
    spheres = [trimesh.creation.icosphere(subdivisions=2 + s % 2, radius=0.5 + 0.1 * s) for s in range(16)]
    real = shape_point_clouds(chairs, 1024, seed=0)
    res = compare_shape_sets(shape_point_clouds(spheres, 1024, seed=100), real)
    assert res["cov"] <= 2 / 16  # every sphere is nearest to the same one or two chairs
    assert res["nna"] >= 0.95  # spheres and chairs are told apart
    assert res["mmd"] > 2 * res["real_mmd"]  # far from every chair (3x here), against chairs among themselves
    assert res["real_cov"] > res["cov"] and res["real_nna"] < res["nna"]


def test_two_samples_of_one_distribution_have_nna_near_one_half():
    a = shape_point_clouds(_random_boxes(40, 1), 256, seed=0)
    b = shape_point_clouds(_random_boxes(40, 2), 256, seed=1000)
    res = compare_shape_sets(a, b)
    # 80 shapes: the standard deviation of an accuracy of 0.5 is about 0.056
    assert abs(res["nna"] - 0.5) < 0.2 and abs(res["real_nna"] - 0.5) < 0.25
    assert res["cov"] > 0.4 and res["mmd"] < 2 * res["real_mmd"]


def test_set_metrics_on_a_hand_made_matrix():
    # 2 generated, 3 real: both generated nearest to real 0
    d_gr = torch.tensor([[0.1, 0.5, 0.9], [0.2, 0.6, 0.4]])
    d_gg = torch.tensor([[0.0, 0.3], [0.3, 0.0]])
    d_rr = torch.tensor([[0.0, 0.05, 0.7], [0.05, 0.0, 0.8], [0.7, 0.8, 0.0]])
    res = set_metrics(d_gr, d_gg, d_rr)
    assert np.isclose(res["cov"], 1 / 3)
    assert np.isclose(res["mmd"], (0.1 + 0.5 + 0.4) / 3)
    # nearest: g0 -> r0 (0.1) wrong, g1 -> r0 (0.2) wrong, r0 -> r1 right, r1 -> r0 right, r2 -> g1 (0.4) wrong
    assert np.isclose(res["nna"], 2 / 5)
    ref, half = real_reference(d_rr, seed=0)
    assert half == 1 and set(ref) == {"cov", "mmd", "nna"}
    with pytest.raises(ValueError, match="matrices"):
        set_metrics(d_gr, d_gg, d_rr[:2, :2])
    with pytest.raises(ValueError, match="point clouds"):
        chamfer_matrix(torch.zeros(3, 3))


@pytest.mark.parametrize("method", ["torch", "kdtree"])
def test_directed_halves_add_up_to_the_chamfer_matrix_and_match_brute_force(method):
    g = torch.Generator().manual_seed(1)
    a, b = torch.rand(3, 200, 3, generator=g), torch.rand(4, 150, 3, generator=g)
    ab, ba = directed_chamfer_matrices(a, b, method=method)
    for i in range(3):
        for j in range(4):
            d = ((a[i].double()[:, None] - b[j].double()[None]) ** 2).sum(-1)
            assert np.isclose(float(ab[i, j]), float(d.min(1).values.mean()), rtol=1e-4)
            assert np.isclose(float(ba[i, j]), float(d.min(0).values.mean()), rtol=1e-4)
    assert torch.allclose(ab + ba, chamfer_matrix(a, b, method=method))


def test_mmd_parts_say_whether_parts_are_missing_or_extra():
    """Real shapes of two separate pieces (points on two unit squares 1 apart in z); a generated copy of only
    the lower piece lacks the upper one: its own points lie on the real surface (extra 0), half the real
    points lie 1 away (missing = 0.5 * 1^2). The reverse (real = one piece, generated = two) swaps the terms."""
    rng = np.random.default_rng(0)
    lower = np.concatenate([rng.random((400, 2)), np.zeros((400, 1))], 1)
    upper = lower + [0.0, 0.0, 1.0]
    two = torch.tensor(np.stack([np.concatenate([lower, upper])] * 3), dtype=torch.float32)  # 800 points each
    one = torch.tensor(np.stack([lower] * 3), dtype=torch.float32)  # the lower piece's 400 points
    res = compare_shape_sets(one, two)
    assert res["mmd_extra"] == pytest.approx(0.0, abs=1e-9)
    assert res["mmd_missing"] == pytest.approx(0.5, rel=1e-5)  # each upper point's nearest is the one below it
    assert res["mmd_extra"] + res["mmd_missing"] == pytest.approx(res["mmd"], rel=1e-9)
    rev = compare_shape_sets(two, one)
    assert rev["mmd_missing"] == pytest.approx(0.0, abs=1e-9) and rev["mmd_extra"] == pytest.approx(0.5, rel=1e-5)
