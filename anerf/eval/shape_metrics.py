"""3D shape metrics of a set of generated shapes against a set of real ones, by Chamfer distance.

As in the 3D generation literature (PointFlow's 1-NNA, Yang et al. 2019; GET3D's COV and MMD,
Gao et al. 2022), each mesh becomes a point cloud and the sets are compared through the matrix of
pairwise Chamfer distances:

* **Points**: :data:`POINTS_PER_SHAPE` (2,048) points per mesh, uniform over its surface area
  (:func:`sample_surface_points`: a triangle drawn with probability proportional to its area, a
  uniform point inside it), so a shape's cloud does not depend on how it was triangulated; the
  draws go through an explicit seeded ``torch.Generator``.
* **Normalisation** (:func:`normalise_points`), the same for every shape: the centre of the
  mesh's axis-aligned bounding box moves to the origin and the box's diagonal is scaled to 1.
  Distances are therefore in units of the shape's own bounding-box diagonal, and the metrics
  judge shape, not position or size (a generator whose chairs are right but too small is not
  penalised).
* **Chamfer distance** (:func:`chamfer_matrix`): ``CD(X, Y) = mean_x min_y |x - y|^2 +
  mean_y min_x |x - y|^2`` (squared distances, PointFlow's form), in squared diagonals.
* From the matrix (:func:`set_metrics`), with G generated and R real shapes:
  ``cov`` the fraction of real shapes that are the nearest real shape of at least one generated
  shape (1 is best; a generator that collapses onto a few shapes covers few); ``mmd`` the mean over
  real shapes of the distance to their nearest generated shape (0 is best: fidelity); ``nna`` the
  leave-one-out 1-nearest-neighbour accuracy of telling the two sets apart in the union (0.5 is
  ideal: the sets are indistinguishable; 1: every shape's nearest neighbour is of its own set;
  well below 0.5: the generated shapes are copies of the real ones).
* ``mmd_extra`` + ``mmd_missing`` = ``mmd`` (:func:`mmd_parts`): the two directed halves of each real
  shape's distance to its nearest generated shape -- material where the real shape has none, real
  parts the generated shape lacks -- so a poor MMD says which of the two it is.

Reference values: a set against itself gives ``cov = 1``, ``mmd = 0``; two disjoint halves of the
real set (:func:`real_reference`) give what a generator of new shapes from the real distribution
reaches at that set size (cov below 1 and nna above 0.5 there come from the finite sets alone).
"""

from __future__ import annotations

import math
import time
from typing import Any, Sequence

import numpy as np
import torch

__all__ = [
    "POINTS_PER_SHAPE",
    "ShapeError",
    "sample_surface_points",
    "normalise_points",
    "shape_point_clouds",
    "chamfer_matrix",
    "directed_chamfer_matrices",
    "mmd_parts",
    "set_metrics",
    "real_reference",
    "compare_shape_sets",
]

POINTS_PER_SHAPE = 2048
#: distance entries of one brute-force block (2^24 floats = 64 MiB)
_BLOCK_ENTRIES = 2**24


class ShapeError(ValueError):
    """A mesh that has no surface to sample (no faces, or zero area)."""


def _triangles(mesh) -> np.ndarray:
    """``(F, 3, 3)`` float64 corners of a ``trimesh.Trimesh`` (or anything with vertices / faces)."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[0] == 0:
        raise ShapeError("the mesh has no faces")
    return v[f]


def sample_surface_points(mesh, n: int = POINTS_PER_SHAPE, generator: torch.Generator | None = None) -> torch.Tensor:
    """``(n, 3)`` float32 points uniform over the surface area of ``mesh`` (its own frame).

    A face is drawn with probability proportional to its area, then a point uniform inside it
    (barycentric ``(u, v)`` reflected into the triangle), so two triangulations of one surface give
    clouds from the same distribution.

    Raises:
        ShapeError: no faces, or every face has zero area.
    """
    tri = torch.from_numpy(_triangles(mesh))
    area = 0.5 * torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]).norm(dim=-1)
    if not torch.isfinite(area).all() or float(area.sum()) <= 0.0:
        raise ShapeError("the mesh has no surface area")
    face = torch.multinomial(area, n, replacement=True, generator=generator)
    uv = torch.rand(n, 2, generator=generator, dtype=torch.float64)
    flip = uv.sum(-1) > 1.0
    uv[flip] = 1.0 - uv[flip]  # the far half of the parallelogram folded back into the triangle
    a, b, c = tri[face, 0], tri[face, 1], tri[face, 2]
    return (a + uv[:, :1] * (b - a) + uv[:, 1:] * (c - a)).float()


def normalise_points(points: torch.Tensor, mesh) -> torch.Tensor:
    """``points (n, 3)`` of ``mesh`` in the common frame: the mesh's bounding-box centre at the origin,
    its bounding-box diagonal 1 (the box of the corners of its faces, so unused vertices do not count)."""
    tri = _triangles(mesh).reshape(-1, 3)
    lo, hi = tri.min(0), tri.max(0)
    diagonal = float(np.linalg.norm(hi - lo))
    if not diagonal > 0.0:
        raise ShapeError("the mesh has zero extent")
    centre = torch.as_tensor((lo + hi) / 2.0, dtype=points.dtype)
    return (points - centre) / diagonal


def shape_point_clouds(meshes: Sequence, n: int = POINTS_PER_SHAPE, seed: int = 0) -> torch.Tensor:
    """``(S, n, 3)``: each mesh sampled (:func:`sample_surface_points`) and normalised
    (:func:`normalise_points`); mesh ``k`` draws from a generator seeded ``seed + k``."""
    clouds = []
    for k, mesh in enumerate(meshes):
        g = torch.Generator().manual_seed(seed + k)
        clouds.append(normalise_points(sample_surface_points(mesh, n, g), mesh))
    if not clouds:
        return torch.zeros(0, n, 3)
    return torch.stack(clouds)


def _check_clouds(x: torch.Tensor, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor) or x.dim() != 3 or x.shape[-1] != 3 or x.shape[1] < 1:
        raise ValueError(f"{name} must be (S, P, 3) point clouds, got {tuple(getattr(x, 'shape', ()))}")
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} holds NaN or infinite points")
    return x


def _augment(x: torch.Tensor, left: bool) -> torch.Tensor:
    """``(..., P, 3)`` -> ``(..., P, 8)`` with ``aug(x, True) . aug(y, False) = |x - y|^2`` (K = 8: the small
    inner dimension torch's matmul handles best; the last three zero)."""
    sq = (x * x).sum(-1, keepdim=True)
    one = torch.ones_like(sq)
    pad = torch.zeros(*x.shape[:-1], 3, dtype=x.dtype, device=x.device)
    return torch.cat([x, sq, one, pad] if left else [-2.0 * x, one, sq, pad], -1)


def _directed_torch(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(ab, ba)`` both ``(N, M)``: ``ab[i, j] = mean_p min_q |a_ip - b_jq|^2`` and ``ba[i, j] = mean_q min_p``,
    brute force in blocks of about :data:`_BLOCK_ENTRIES` distances (float64 accumulation of float32 blocks)."""
    n, p, _ = a.shape
    m, q, _ = b.shape
    A, B = _augment(a, True), _augment(b, False)
    ab = torch.empty(n, m, dtype=torch.float64, device=a.device)
    ba = torch.empty(n, m, dtype=torch.float64, device=a.device)
    per = max(1, _BLOCK_ENTRIES // (p * q))  # pairs per block
    cols = max(1, min(m, per))
    rows = max(1, per // cols)
    for i in range(0, n, rows):
        for j in range(0, m, cols):
            d = torch.einsum("ipk,jqk->ijpq", A[i:i + rows], B[j:j + cols]).clamp_min_(0.0)
            ab[i:i + rows, j:j + cols] = d.amin(3).double().mean(2)
            ba[i:i + rows, j:j + cols] = d.amin(2).double().mean(2)
    return ab, ba


def _directed_kdtree(a: torch.Tensor, b: torch.Tensor, same: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`_directed_torch` through scipy's k-d trees: one tree per shape, each queried with every point of the
    other set at once (on the CPU several times faster than brute force at 2,048 points)."""
    from scipy.spatial import cKDTree

    an = a.detach().cpu().double().numpy()
    bn = an if same else b.detach().cpu().double().numpy()
    n, p, _ = an.shape
    m, q, _ = bn.shape
    ba = np.empty((n, m))  # ba[i, j]: b_j's points to their nearest in a_i
    flat_b = bn.reshape(-1, 3)
    for i in range(n):
        dist, _ = cKDTree(an[i]).query(flat_b, k=1, workers=-1)
        ba[i] = (dist.reshape(m, q) ** 2).mean(1)
    if same:
        ab = ba.T.copy()
    else:
        ab = np.empty((n, m))
        flat_a = an.reshape(-1, 3)
        for j in range(m):
            dist, _ = cKDTree(bn[j]).query(flat_a, k=1, workers=-1)
            ab[:, j] = (dist.reshape(n, p) ** 2).mean(1)
    return torch.from_numpy(ab), torch.from_numpy(ba)


def directed_chamfer_matrices(a: torch.Tensor, b: torch.Tensor | None = None, *,
                              method: str = "auto") -> tuple[torch.Tensor, torch.Tensor]:
    """The two halves of :func:`chamfer_matrix`: ``(ab, ba)``, both ``(N, M)`` float64 on ``a``'s device,
    ``ab[i, j] = mean_p min_q |a_ip - b_jq|^2`` (how far ``a_i``'s points lie from ``b_j``'s surface) and
    ``ba[i, j] = mean_q min_p |a_ip - b_jq|^2`` (how far ``b_j``'s points lie from ``a_i``'s); arguments as
    :func:`chamfer_matrix`'s (``b=None``: ``a`` against itself, zero diagonals)."""
    a = _check_clouds(a, "a")
    same = b is None
    b = a if same else _check_clouds(b, "b")
    if method not in ("auto", "torch", "kdtree"):
        raise ValueError(f"method must be 'auto', 'torch' or 'kdtree', got {method!r}")
    if a.shape[0] == 0 or b.shape[0] == 0:
        empty = torch.zeros(a.shape[0], b.shape[0], dtype=torch.float64, device=a.device)
        return empty, empty.clone()
    if method == "auto":
        method = "kdtree" if a.device.type == "cpu" else "torch"
    if method == "kdtree":
        ab, ba = _directed_kdtree(a, b, same)
    else:
        ab, ba = _directed_torch(a.float(), b.to(a.device).float())
    ab, ba = ab.to(a.device), ba.to(a.device)
    if same:
        ab.fill_diagonal_(0.0)
        ba.fill_diagonal_(0.0)
    return ab, ba


def chamfer_matrix(a: torch.Tensor, b: torch.Tensor | None = None, *, method: str = "auto") -> torch.Tensor:
    """``(N, M)`` float64 Chamfer distances ``mean_p min_q |a_ip - b_jq|^2 + mean_q min_p |a_ip - b_jq|^2``.

    Args:
        a: ``(N, P, 3)`` point clouds.
        b: ``(M, Q, 3)`` point clouds; ``None``: ``a`` against itself (symmetric, zero diagonal).
        method: ``"torch"`` (brute force in blocks, any device: the choice on a GPU), ``"kdtree"``
            (scipy's k-d trees on the CPU) or ``"auto"`` (k-d trees for CPU tensors, torch otherwise).

    Returns:
        ``(N, M)`` on ``a``'s device.
    """
    ab, ba = directed_chamfer_matrices(a, b, method=method)
    return ab + ba


def mmd_parts(d_extra: torch.Tensor, d_missing: torch.Tensor) -> dict[str, float]:
    """MMD split into its two directed terms: for each real shape its nearest generated one by Chamfer (the
    pairing of ``mmd``), then the mean over real shapes of ``mmd_extra`` -- the generated shape's points'
    distance to the real surface (material where the real shape has none) -- and of ``mmd_missing`` -- the
    real shape's points' distance to the generated surface (real parts the generated shape lacks);
    ``mmd_extra + mmd_missing = mmd``. ``d_extra``, ``d_missing``: ``(G, R)``, the ``(ab, ba)`` of
    :func:`directed_chamfer_matrices` (generated, real)."""
    nearest = (d_extra + d_missing).argmin(0)  # (R,): each real shape's nearest generated shape
    cols = torch.arange(d_extra.shape[1], device=d_extra.device)
    return {"mmd_extra": float(d_extra[nearest, cols].double().mean()),
            "mmd_missing": float(d_missing[nearest, cols].double().mean())}


def set_metrics(d_gr: torch.Tensor, d_gg: torch.Tensor, d_rr: torch.Tensor) -> dict[str, float]:
    """``{"cov", "mmd", "nna"}`` of G generated against R real shapes from their Chamfer matrices.

    Args:
        d_gr: ``(G, R)`` generated-to-real distances.
        d_gg: ``(G, G)`` among the generated; d_rr: ``(R, R)`` among the real (diagonals ignored).

    ``nna``: each of the ``G + R`` shapes is labelled by its nearest other shape of the union (ties
    to the first in order, generated before real); the fraction labelled right.
    """
    g, r = d_gr.shape
    if g < 1 or r < 1 or d_gg.shape != (g, g) or d_rr.shape != (r, r):
        raise ValueError(f"need (G, R), (G, G), (R, R) matrices with G, R >= 1, got {tuple(d_gr.shape)}, "
                         f"{tuple(d_gg.shape)}, {tuple(d_rr.shape)}")
    d_gr, d_gg, d_rr = d_gr.double(), d_gg.double(), d_rr.double()
    nearest_real = d_gr.argmin(1)  # for each generated shape
    cov = nearest_real.unique().numel() / r
    mmd = float(d_gr.min(0).values.mean())
    full = torch.cat([torch.cat([d_gg, d_gr], 1), torch.cat([d_gr.T, d_rr], 1)], 0).clone()
    full.fill_diagonal_(math.inf)  # leave-one-out
    label = torch.cat([torch.zeros(g, dtype=torch.bool), torch.ones(r, dtype=torch.bool)]).to(full.device)
    nearest = full.argmin(1)
    nna = float((label[nearest] == label).double().mean()) if g + r > 2 else float("nan")
    return {"cov": float(cov), "mmd": mmd, "nna": nna}


def real_reference(d_rr: torch.Tensor, seed: int = 0) -> tuple[dict[str, float], int]:
    """``(metrics, half)``: :func:`set_metrics` of two disjoint random halves of the real set (one half as the
    "generated" set), from the real shapes' ``(R, R)`` Chamfer matrix; ``half`` shapes each."""
    r = d_rr.shape[0]
    if r < 2:
        raise ValueError(f"the real-vs-real reference needs at least 2 real shapes, got {r}")
    order = torch.randperm(r, generator=torch.Generator().manual_seed(seed))
    half = r // 2
    ia, ib = order[:half].to(d_rr.device), order[half:2 * half].to(d_rr.device)
    return set_metrics(d_rr[ia][:, ib], d_rr[ia][:, ia], d_rr[ib][:, ib]), half


def compare_shape_sets(generated: torch.Tensor, real: torch.Tensor, *, seed: int = 0, method: str = "auto",
                       real_matrix: torch.Tensor | None = None) -> dict[str, Any]:
    """Shape metrics of generated against real point clouds (both ``(S, P, 3)``, normalised), with the
    real-vs-real reference.

    Args:
        generated: ``(G, P, 3)``; real: ``(R, P, 3)``.
        seed: which real halves the reference compares.
        method: see :func:`chamfer_matrix`.
        real_matrix: ``(R, R)`` Chamfer matrix of ``real`` computed before (it depends only on the real set).

    Returns:
        ``{"cov", "mmd", "nna", "mmd_extra", "mmd_missing", "real_cov", "real_mmd", "real_nna", "n_generated",
        "n_real", "n_real_half", "chamfer_seconds"}`` (:func:`mmd_parts` for the two MMD terms).
    """
    t0 = time.perf_counter()
    d_rr = chamfer_matrix(real, method=method) if real_matrix is None else real_matrix
    d_gg = chamfer_matrix(generated, method=method)
    extra, missing = directed_chamfer_matrices(generated, real, method=method)
    d_gr = extra + missing
    res: dict[str, Any] = set_metrics(d_gr, d_gg, d_rr.to(d_gr.device))
    res.update(mmd_parts(extra, missing))
    ref, half = real_reference(d_rr, seed)
    res.update({f"real_{k}": v for k, v in ref.items()})
    res.update({"n_generated": int(generated.shape[0]), "n_real": int(real.shape[0]), "n_real_half": half,
                "chamfer_seconds": time.perf_counter() - t0})
    return res
