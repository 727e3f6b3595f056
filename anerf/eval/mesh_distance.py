"""Distances between two surfaces, for extracted meshes against their source: Chamfer distance and
F-score on points sampled uniformly by area.

- :func:`surface_points`: ``n`` points on a mesh, uniform by area, seeded (the same mesh and seed
  give the same points);
- :func:`nearest_distances`: for each point of one set, the distance to the nearest of the other;
- :func:`chamfer_distance`: the mean of the two directions' mean nearest distances (the symmetric,
  un-squared Chamfer distance, in the points' units);
- :func:`fscore`: the harmonic mean of precision (the fraction of reconstructed points within
  ``tau`` of the reference) and recall (reference points within ``tau`` of the reconstruction),
  as in Tanks and Temples / Knapitsch et al. 2017;
- :func:`compare_meshes`: both, in units of the reference's bounding-box diagonal.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["surface_points", "nearest_distances", "chamfer_distance", "fscore", "compare_meshes",
           "bounding_box_diagonal"]


def surface_points(mesh, n: int, seed: int = 0) -> np.ndarray:
    """``(n, 3)`` points on ``mesh``'s faces, uniform by area (faces drawn by area, then a uniform
    point in the triangle)."""
    faces = np.asarray(mesh.faces)
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    if len(faces) == 0:
        raise ValueError("the mesh has no faces to sample")
    tri = verts[faces]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not area.sum() > 0:
        raise ValueError("the mesh has zero area")
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(faces), size=int(n), p=area / area.sum())
    u, v = rng.random(int(n)), rng.random(int(n))
    flip = u + v > 1.0  # fold the square onto the triangle
    u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
    t = tri[pick]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def nearest_distances(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``(N,)`` distance from each of ``points (N, 3)`` to its nearest point of ``reference (M, 3)``."""
    from scipy.spatial import cKDTree

    return cKDTree(np.asarray(reference, dtype=np.float64)).query(np.asarray(points, dtype=np.float64))[0]


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """``(mean_a d(a, B) + mean_b d(b, A)) / 2`` of point sets ``(N, 3)``, ``(M, 3)``."""
    return 0.5 * float(nearest_distances(a, b).mean() + nearest_distances(b, a).mean())


def fscore(reconstruction: np.ndarray, reference: np.ndarray, tau: float) -> dict[str, float]:
    """Precision, recall and F-score at distance ``tau`` (0 when both are 0)."""
    precision = float((nearest_distances(reconstruction, reference) <= tau).mean())
    recall = float((nearest_distances(reference, reconstruction) <= tau).mean())
    f = 0.0 if precision + recall == 0 else 2.0 * precision * recall / (precision + recall)
    return {"precision": precision, "recall": recall, "fscore": f}


def bounding_box_diagonal(mesh) -> float:
    """Length of the diagonal of ``mesh``'s axis-aligned bounding box."""
    lo, hi = np.asarray(mesh.bounds, dtype=np.float64)
    return float(np.linalg.norm(hi - lo))


def compare_meshes(reconstruction, reference, n: int = 100_000, seed: int = 0,
                   thresholds: tuple[float, ...] = (0.01, 0.02)) -> dict[str, Any]:
    """Chamfer distance and F-scores of ``reconstruction`` against ``reference`` on ``n`` points each,
    lengths in units of the reference's bounding-box diagonal (``thresholds`` too).

    Returns:
        ``{"diagonal", "chamfer", "fscore": {"0.01": {...}, ...}, "points"}``.
    """
    diagonal = bounding_box_diagonal(reference)
    a = surface_points(reconstruction, n, seed) / diagonal
    b = surface_points(reference, n, seed + 1) / diagonal
    return {"diagonal": diagonal, "chamfer": chamfer_distance(a, b), "points": int(n),
            "fscore": {f"{t:g}": fscore(a, b, t) for t in thresholds}}
