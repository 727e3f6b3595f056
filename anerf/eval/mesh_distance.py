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
    """``(n, 3)`` float64 points on ``mesh``'s faces, uniform by area, from ``seed``: the shape metrics'
    sampler (:func:`anerf.eval.shape_metrics.sample_surface_points`; ``ValueError`` for a mesh without
    faces or area)."""
    import torch

    from anerf.eval.shape_metrics import sample_surface_points

    return sample_surface_points(mesh, int(n), torch.Generator().manual_seed(int(seed))).double().numpy()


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
