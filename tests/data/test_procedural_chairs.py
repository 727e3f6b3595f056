"""The procedural chair generator (anerf.data.meshes.procedural_chairs)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scipy.spatial import ConvexHull
from skimage.draw import polygon

from anerf.data.meshes import (
    BACK_STYLES,
    BASE_TYPES,
    LEG_PROFILES,
    SEAT_SHAPES,
    ChairParams,
    MeshNormalisation,
    build_chair_mesh,
    build_chair_parts,
    procedural_chair,
    sample_chair_params,
)

N_DIVERSITY = 300


def test_same_seed_gives_identical_chair():
    m1, p1 = procedural_chair(7)
    m2, p2 = procedural_chair(7)
    assert p1 == p2
    np.testing.assert_array_equal(m1.vertices, m2.vertices)
    np.testing.assert_array_equal(m1.faces, m2.faces)
    np.testing.assert_array_equal(m1.visual.vertex_colors, m2.visual.vertex_colors)
    m3, p3 = procedural_chair(8)
    assert p3 != p1


def test_params_round_trip_through_json():
    for seed in range(20):
        p = sample_chair_params(seed)
        text = json.dumps(p.to_dict())
        q = ChairParams.from_dict(json.loads(text))
        assert q == p
        np.testing.assert_array_equal(build_chair_mesh(q).vertices, build_chair_mesh(p).vertices)
    split = {**p.shape_params(), **p.appearance_params()}
    assert split == p.to_dict()
    assert not set(p.shape_params()) & set(p.appearance_params())
    assert set(p.appearance_params()) == {"seat_color", "frame_color", "back_color", "roughness", "metallic"}


def test_invalid_params_are_rejected():
    with pytest.raises(ValueError, match="unknown"):
        ChairParams.from_dict({"seat_widht": 0.4})
    with pytest.raises(ValueError, match="back_style"):
        ChairParams(back_style="throne")
    with pytest.raises(ValueError, match="seat_width"):
        ChairParams(seat_width=-0.1)
    with pytest.raises(ValueError, match="seat_color"):
        ChairParams(seat_color=(1.5, 0.0, 0.0))


def test_appearance_only_changes_colours():
    a, b = sample_chair_params(3), sample_chair_params(11)
    mixed = a.with_appearance(b)
    assert mixed.shape_params() == a.shape_params()
    assert mixed.appearance_params() == b.appearance_params()
    ma, mm = build_chair_mesh(a), build_chair_mesh(mixed)
    np.testing.assert_array_equal(ma.vertices, mm.vertices)
    np.testing.assert_array_equal(ma.faces, mm.faces)
    assert not np.array_equal(ma.visual.vertex_colors, mm.visual.vertex_colors)
    assert mm.metadata["pbr"] == {"roughness": b.roughness, "metallic": b.metallic}
    # a separate appearance seed keeps the shape of the shape seed
    c = sample_chair_params(3, appearance_seed=99)
    assert c.shape_params() == a.shape_params() and c.appearance_params() != a.appearance_params()
    assert sample_chair_params(3, appearance_seed=3) == a


def test_every_part_is_a_closed_outward_solid():
    for seed in range(80):
        parts = build_chair_parts(sample_chair_params(seed))
        for part in parts:
            m = part.mesh
            assert m.is_watertight and m.is_winding_consistent, (seed, part.name)
            assert m.volume > 0, (seed, part.name)  # outward normals
            assert part.role in ("seat", "frame", "back")


def test_components_of_the_concatenated_mesh_are_watertight():
    for seed in range(10):
        mesh, _ = procedural_chair(seed)
        comps = mesh.split(only_watertight=False)
        assert len(comps) == len(mesh.metadata["part_names"])
        assert all(c.is_watertight for c in comps)
        assert len(mesh.metadata["face_part"]) == len(mesh.faces)
    raw = build_chair_mesh(sample_chair_params(0), normalise=False)
    assert "normalisation" not in raw.metadata and raw.bounds[0, 2] == 0.0


def test_frame_convention_z_up_front_minus_y():
    """The seat is the highest thing of a stool; a back rises above the seat on the +y side."""
    for seed in range(60):
        p = sample_chair_params(seed)
        parts = {q.name: q.mesh for q in build_chair_parts(p)}
        seat = parts["seat"]
        assert np.isclose(seat.bounds[1, 2], p.seat_height)
        back = [m for n, m in parts.items() if n.startswith("back_")]
        if p.back_style == "none":
            assert not back
            continue
        top = max(m.bounds[1, 2] for m in back)
        assert top > p.seat_height + 0.5 * p.back_height
        back_y = np.mean([m.centroid[1] for m in back])
        assert back_y > seat.centroid[1] + 0.1 * p.seat_depth
        # the tilt leans the top of the back further towards +y
        high = np.concatenate([m.vertices[m.vertices[:, 2] > top - 0.02] for m in back])
        low = np.concatenate([m.vertices[m.vertices[:, 2] < p.seat_height + 0.05] for m in back])
        if p.back_tilt > 0.1:
            assert high[:, 1].mean() > low[:, 1].mean()


def _silhouette(parts, norm: MeshNormalisation, axes: list[int], res: int) -> np.ndarray:
    """Exact binary silhouette ``(res, res)`` of the normalised chair seen along the missing
    axis: every part is convex, so its projection is the convex hull of its vertices."""
    img = np.zeros((res, res), bool)
    for part in parts:
        px = (norm.apply(part.mesh.vertices)[:, axes] + 1.0) / 2.0 * res - 0.5
        hull = px[ConvexHull(px).vertices]
        rr, cc = polygon(res - 1 - hull[:, 1], hull[:, 0], shape=img.shape)
        img[rr, cc] = True
    return img


@pytest.fixture(scope="module")
def population():
    """``N_DIVERSITY`` chairs: params, normalised meshes, parts (chair frame) and silhouettes
    ``(N, 2, 24, 24)`` (side view, front view)."""
    params = [sample_chair_params(seed) for seed in range(N_DIVERSITY)]
    meshes, parts, sils = [], [], []
    for p in params:
        mesh, chair_parts = build_chair_mesh(p), build_chair_parts(p)
        norm = MeshNormalisation.from_dict(mesh.metadata["normalisation"])
        side = _silhouette(chair_parts, norm, [1, 2], 24)  # seen along x: the profile
        front = _silhouette(chair_parts, norm, [0, 2], 24)  # seen along y
        meshes.append(mesh)
        parts.append(chair_parts)
        sils.append(np.stack([side, front]))
    return params, meshes, parts, np.stack(sils)


def test_chairs_fit_the_unit_cube_and_stand_on_the_floor(population):
    _, meshes, parts, _ = population
    for seed, (mesh, chair_parts) in enumerate(zip(meshes, parts)):
        lo, hi = mesh.bounds
        assert np.all(lo >= -1 - 1e-9) and np.all(hi <= 1 + 1e-9), seed
        assert np.isclose(np.max(hi - lo) / 2, 1.0), seed
        # floor at z = 0 in the chair frame; normalisation maps the parts onto the mesh
        raw = np.concatenate([q.mesh.vertices for q in chair_parts])
        assert raw[:, 2].min() == 0.0, seed
        norm = MeshNormalisation.from_dict(mesh.metadata["normalisation"])
        np.testing.assert_allclose(norm.apply(raw), mesh.vertices, atol=1e-12)


def test_all_discrete_styles_occur(population):
    params = population[0]
    for name, options in (("base_type", BASE_TYPES), ("back_style", BACK_STYLES),
                          ("seat_shape", SEAT_SHAPES), ("leg_profile", LEG_PROFILES)):
        counts = {o: sum(getattr(p, name) == o for p in params) for o in options}
        # drawn uniformly: each option near N / len(options)
        assert min(counts.values()) > 0.5 * N_DIVERSITY / len(options), (name, counts)
    assert 0.2 < np.mean([p.arm_rests for p in params]) < 0.6
    combos = {(p.base_type, p.back_style, p.seat_shape, p.leg_profile, p.arm_rests) for p in params}
    assert len(combos) > 0.5 * N_DIVERSITY


def test_silhouettes_are_diverse(population):
    params, sils = population[0], population[3]
    n = len(sils)
    flat = sils.reshape(n, -1)
    distinct = len({row.tobytes() for row in np.packbits(flat, axis=1)})
    assert distinct > 0.9 * n
    # the side profile alone, at a coarse 24 x 24
    side = sils[:, 0].reshape(n, -1).astype(np.float64)
    inter = side @ side.T
    area = side.sum(1)
    iou = inter / (area[:, None] + area[None, :] - inter)
    pairs = np.triu_indices(n, 1)
    assert iou[pairs].mean() < 0.4
    assert np.median(iou[pairs]) < 0.4
    # no two chairs share the same profile
    assert iou[pairs].max() < 0.99
    # and appearance is not what makes them differ: one seed's shape is one silhouette
    p = params[0]
    q = p.with_appearance(params[1])
    norm = MeshNormalisation.from_dict(build_chair_mesh(q).metadata["normalisation"])
    np.testing.assert_array_equal(_silhouette(build_chair_parts(q), norm, [1, 2], 24), sils[0, 0])


def test_colours_follow_part_roles():
    p = dataclasses.replace(
        sample_chair_params(5), back_style="slatted",
        seat_color=(1.0, 0.0, 0.0), frame_color=(0.0, 1.0, 0.0), back_color=(0.0, 0.0, 1.0),
    )
    expect = {"seat": [255, 0, 0, 255], "frame": [0, 255, 0, 255], "back": [0, 0, 255, 255]}
    parts = build_chair_parts(p)
    assert {q.role for q in parts} == set(expect)
    for q in parts:
        assert np.all(q.mesh.visual.vertex_colors == expect[q.role]), q.name
