"""Multiview consistency of depth maps and cameras: does view A's geometry land where view B sees it?

:func:`reproject_depth` is a *forward* check. Every valid pixel of view A is unprojected with
its depth and A's intrinsics (Kornia's ``depth_to_3d_v2`` with our ``K``: pixel centres at
integers), moved into view B with the two camera-to-world poses, and projected with B's
intrinsics to a sub-pixel position ``(u, v)`` where the point's predicted B depth is ``z_pred``.
B's depth is read at ``(u, v)`` by bilinear interpolation of **inverse** depth over the 2 x 2
pixel block around it:

* ``1 / z`` is affine in pixel coordinates on a plane (``n . X = d`` gives
  ``1 / z = n . K^-1 [u, v, 1] / d``), so bilinear interpolation of ``1 / z`` is exact on a
  planar facet, whereas interpolating ``z`` itself has an error of second order in the slope;
* by default (``interpolation="quadratic"``) a second-order term is added,
  ``-fu (1 - fu) w_uu / 2 - fv (1 - fv) w_vv / 2`` for ``w = 1/z``, with the second differences
  of the surrounding 4 x 4 pixels combined by a minmod limiter. It is 0 on planes (so planar
  facets stay exact) and next to a crease, and it cuts the bilinear error on curved surfaces
  that are not planar at the scale of a pixel (measured: the Stanford bunny at 64 px, median
  depth error 1.1e-3 -> 0.9e-3 of its radius with exact ray-cast depth; a smooth sphere 4x
  lower). ``interpolation="bilinear"`` gives the plain bilinear value;
* the block is used only when all four pixels are valid (inside B's mask) and do not straddle
  a depth discontinuity (their inverse depths differ by less than ``discontinuity_tol``
  relative), so no background or occluder leaks into the value;
* the block is used only where B's depth map *resolves* the surface: its 4 x 4 support is
  valid and the interpolation error bound ``z^2 (|w_uu| + |w_vv|) / 8`` is below
  ``max_interp_error`` (1e-3 of the scene scale by default). Planes pass at any slope; depth
  jumps, creases and parts only a few pixels across (chair legs and slats at 64 px) do not, so
  they are not tested -- at 64 px they gave median depth errors of 3e-3 with *exact* ray-cast
  depth and exact cameras, a limit of the sampling, not an error of the data;
* the point is *visible* in B when the sampled depth agrees with ``z_pred`` within the
  occlusion tolerance ``occlusion_tol * scene_scale``. ``visible_fraction`` is visible over
  testable points and ``testable_fraction`` testable over valid A pixels.

For visible points it reports

* the **reprojection error** in pixels, forward-backward: B's sampled depth at ``(u, v)`` is
  unprojected to a world point, projected back into A and compared with the A pixel it came
  from (0 exactly when the depths agree; it is the depth disagreement seen along B's ray,
  measured in A's image);
* the **depth error** ``|z_B(sampled) - z_pred| / scene_scale``;
* the **colour difference** (mean absolute difference over RGB of A's pixel and B's colour
  bilinearly sampled at ``(u, v)``) when images are given -- reported, never thresholded by
  default, since shading and anti-aliasing legitimately differ between views.

How this differs from Kornia's ``warp_frame_depth``: that function *backward*-warps a source
image into the destination view using the **destination's** depth, one shared ``K``, and
``grid_sample`` (bilinear interpolation of the *values themselves*, zeros outside, no
visibility or discontinuity test). Here both views have their own intrinsics, each view's
depth is used in its own frame, the depth read in the other view is interpolated in ``1 / z``
only inside masked, continuous blocks, occlusion is tested explicitly, and the result is a set
of per-point errors rather than a warped image. ``warp_frame_depth`` is not used anywhere in
this module (the colour check samples B's image at the already-projected positions with the
same 2 x 2 blocks as the depth).

Datasets on disk are checked by :func:`anerf.eval.dataset_check.check_dataset` (their depth maps read by
:func:`anerf.data.depth_views.load_depth_views`); rendered test views of a mesh come from
:func:`anerf.data.render.consistency_views.consistency_views`.

Blind spot, measured: a principal-point error along the cameras' x axis shears every
reconstruction along x, and planes containing that direction are unchanged -- for look-at
cameras in a z-up world (x horizontal) that is every horizontal plane. On a boxy procedural
chair a 0.5 px ``cx`` error therefore leaves the median untouched (only the p95 grows), while
the same error on a curved object, a ``cy`` error, a focal error, a resize rule or a pose
convention error all fail the check.

All geometry is computed in float64, whatever the input dtype.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from kornia.geometry.camera import project_points, unproject_points
from kornia.geometry.depth import depth_to_3d_v2

from anerf.geometry.cameras import Cameras
from anerf.geometry.conventions import invert_pose

__all__ = [
    "ReprojectionResult",
    "Thresholds",
    "reproject_depth",
    "reproject_pairs",
    "overlapping_pairs",
    "sample_pairs",
]


# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------
def _quantile(x: torch.Tensor, q: float) -> float:
    """``q``-quantile (linear interpolation) of a 1-D tensor; NaN when empty.

    numpy rather than ``torch.quantile``, which refuses inputs above 2^24 elements.
    """
    if x.numel() == 0:
        return float("nan")
    return float(np.quantile(x.detach().double().cpu().numpy(), q))


@dataclass
class ReprojectionResult:
    """Per-point errors of the points of view A that are visible in view B (``N`` of them), for a
    batch of ``P`` (directed) pairs A -> B.

    Attributes:
        reprojection_px: ``(N,)`` forward-backward reprojection error in pixels of view A.
        depth_rel: ``(N,)`` ``|z_B(sampled) - z_pred| / scene_scale``.
        color_diff: ``(N,)`` mean absolute RGB difference in ``[0, 1]``, or ``None`` without images.
        pixels_a: ``(N, 2)`` the A pixels ``(u, v)`` (integers).
        pixels_b: ``(N, 2)`` where they project in B ``(u, v)`` (sub-pixel).
        batch_index: ``(N,)`` which pair of the batch each point belongs to.
        valid_per_pair: ``(P,)`` valid A pixels of each pair (the denominator of the testable fraction).
        in_view_per_pair: ``(P,)`` of those, projected in front of B onto a valid, continuous 2 x 2 block.
        scene_scale: the length that relative depth errors and tolerances are measured in
            (NaN for pooled objects of different scales).
    """

    reprojection_px: torch.Tensor
    depth_rel: torch.Tensor
    color_diff: torch.Tensor | None
    pixels_a: torch.Tensor
    pixels_b: torch.Tensor
    batch_index: torch.Tensor
    valid_per_pair: torch.Tensor
    in_view_per_pair: torch.Tensor
    scene_scale: float

    # ------------------------------------------------------------------ counts
    @property
    def count(self) -> int:
        """Number of visible points ``N``."""
        return int(self.reprojection_px.numel())

    @property
    def num_pairs(self) -> int:
        return int(self.valid_per_pair.numel())

    @property
    def num_valid(self) -> int:
        return int(self.valid_per_pair.sum())

    @property
    def num_in_view(self) -> int:
        return int(self.in_view_per_pair.sum())

    @property
    def num_visible(self) -> int:
        return self.count

    @property
    def visible_per_pair(self) -> torch.Tensor:
        """``(P,)`` visible points of each pair."""
        return torch.bincount(self.batch_index.cpu(), minlength=self.num_pairs)

    @property
    def visible_fraction(self) -> float:
        """Visible points over the testable ones (A pixels landing on a usable block of B; NaN when none).

        Low only when depths disagree beyond the occlusion tolerance -- occlusions, or wrong cameras.
        """
        return self.count / self.num_in_view if self.num_in_view else float("nan")

    @property
    def testable_fraction(self) -> float:
        """Testable points over valid A pixels: how much of A could be checked at all."""
        return self.num_in_view / self.num_valid if self.num_valid else float("nan")

    # ------------------------------------------------------------------ statistics
    @property
    def median_px(self) -> float:
        return _quantile(self.reprojection_px, 0.5)

    @property
    def p95_px(self) -> float:
        return _quantile(self.reprojection_px, 0.95)

    @property
    def median_depth_rel(self) -> float:
        return _quantile(self.depth_rel, 0.5)

    @property
    def p95_depth_rel(self) -> float:
        return _quantile(self.depth_rel, 0.95)

    @property
    def median_color_diff(self) -> float | None:
        return None if self.color_diff is None else _quantile(self.color_diff, 0.5)

    def summary(self) -> dict[str, Any]:
        """JSON-able summary (NaN where there are no points)."""
        return {
            "median_px": self.median_px, "p95_px": self.p95_px,
            "median_depth_rel": self.median_depth_rel, "p95_depth_rel": self.p95_depth_rel,
            "visible_fraction": self.visible_fraction, "testable_fraction": self.testable_fraction,
            "count": self.count,
            "num_valid": self.num_valid, "num_in_view": self.num_in_view,
            "median_color_diff": self.median_color_diff,
        }

    # ------------------------------------------------------------------ combining
    def select_pairs(self, pairs: Sequence[int] | torch.Tensor) -> "ReprojectionResult":
        """The result restricted to some pairs of the batch (renumbered ``0..k-1`` in the given order)."""
        idx = torch.as_tensor(pairs, dtype=torch.long).reshape(-1)
        remap = torch.full((self.num_pairs,), -1, dtype=torch.long)
        remap[idx] = torch.arange(idx.numel())
        new = remap.to(self.batch_index.device)[self.batch_index]
        keep = new >= 0
        order = torch.argsort(new[keep], stable=True)
        pick = lambda t: t[keep][order]  # noqa: E731
        return ReprojectionResult(
            reprojection_px=pick(self.reprojection_px), depth_rel=pick(self.depth_rel),
            color_diff=None if self.color_diff is None else pick(self.color_diff),
            pixels_a=pick(self.pixels_a), pixels_b=pick(self.pixels_b), batch_index=pick(new),
            valid_per_pair=self.valid_per_pair[idx.to(self.valid_per_pair.device)],
            in_view_per_pair=self.in_view_per_pair[idx.to(self.in_view_per_pair.device)],
            scene_scale=self.scene_scale,
        )

    @staticmethod
    def cat(results: Sequence["ReprojectionResult"]) -> "ReprojectionResult":
        """Pool several results (pair indices are offset so they stay distinct)."""
        if not results:
            raise ValueError("cannot concatenate an empty list of results")
        scales = {r.scene_scale for r in results}
        offsets = np.cumsum([0] + [r.num_pairs for r in results]).tolist()
        colors = [r.color_diff for r in results]
        return ReprojectionResult(
            reprojection_px=torch.cat([r.reprojection_px for r in results]),
            depth_rel=torch.cat([r.depth_rel for r in results]),
            color_diff=torch.cat(colors) if all(c is not None for c in colors) else None,  # type: ignore[arg-type]
            pixels_a=torch.cat([r.pixels_a for r in results]),
            pixels_b=torch.cat([r.pixels_b for r in results]),
            batch_index=torch.cat([r.batch_index + o for r, o in zip(results, offsets)]),
            valid_per_pair=torch.cat([r.valid_per_pair for r in results]),
            in_view_per_pair=torch.cat([r.in_view_per_pair for r in results]),
            # objects of different scales: the errors are relative already
            scene_scale=scales.pop() if len(scales) == 1 else float("nan"),
        )


@dataclass
class Thresholds:
    """Pass criteria of :func:`check_dataset`: both medians within bounds and some point visible.

    Attributes:
        max_median_px: largest allowed median reprojection error (pixels).
        max_depth_rel: largest allowed median relative depth error.
        min_visible_fraction: smallest allowed visible fraction (visible over testable points;
            0 = off, the default). Occlusions lower it legitimately; wrong cameras fail the depth
            bound first.
    """

    max_median_px: float = 0.05
    max_depth_rel: float = 1e-3
    min_visible_fraction: float = 0.0

    @classmethod
    def coerce(cls, value: "Thresholds | Mapping[str, float] | None") -> "Thresholds":
        if value is None:
            return cls()
        if isinstance(value, Thresholds):
            return value
        return cls(**dict(value))

    def passed(self, median_px: float, median_depth_rel: float, count: int,
               visible_fraction: float | None = None) -> bool:
        # NaN comparisons are False, so an empty check fails
        ok = count > 0 and median_px <= self.max_median_px and median_depth_rel <= self.max_depth_rel
        if self.min_visible_fraction > 0:
            ok = ok and visible_fraction is not None and visible_fraction >= self.min_visible_fraction
        return bool(ok)


# ---------------------------------------------------------------------------------------------
# the core check
# ---------------------------------------------------------------------------------------------
def _batched(depth: torch.Tensor, name: str) -> torch.Tensor:
    if depth.dim() == 2:
        depth = depth[None]
    if depth.dim() != 3:
        raise ValueError(f"{name} must be (B, H, W) or (H, W), got {tuple(depth.shape)}")
    return depth


def _expand_cameras(cams: Cameras, b: int, name: str) -> tuple[torch.Tensor, torch.Tensor]:
    """``(K (B, 3, 3), c2w (B, 4, 4))`` in float64, broadcasting a single camera."""
    K = cams.intrinsics.K.double()
    c2w = cams.c2w.double()
    if len(cams) == 1 and b != 1:
        K, c2w = K.expand(b, 3, 3), c2w.expand(b, 4, 4)
    if K.shape[0] != b:
        raise ValueError(f"{name} has {len(cams)} cameras for {b} depth maps")
    return K, c2w


def _minmod(x: torch.Tensor) -> torch.Tensor:
    """Along the last dim: the value of smallest magnitude when all share a sign, else 0."""
    same = (x > 0).all(-1) | (x < 0).all(-1)
    smallest = x.gather(-1, x.abs().argmin(-1, keepdim=True))[..., 0]
    return torch.where(same, smallest, torch.zeros_like(smallest))


def _curvature_features(inv: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Per pixel of ``(B, H, W)`` inverse depth: ``(B*H*W, 5)`` = ``w_uu, w_vv``, max and min of
    ``w`` over the 3 x 3 window, and whether that window is all valid (1.0 / 0.0).

    Outside the image counts as valid (the image border is no silhouette); there the second
    difference across the border is unknown and set to 0 (no curvature correction, no bound)."""
    b, h, w = inv.shape
    ipad = torch.nn.functional.pad(inv[:, None], (1, 1, 1, 1), mode="replicate")[:, 0]
    vpad = torch.nn.functional.pad(valid[:, None].to(inv.dtype), (1, 1, 1, 1), value=1.0)[:, 0]

    def win(t: torch.Tensor, dv: int, du: int) -> torch.Tensor:
        return t[:, 1 + dv:1 + dv + h, 1 + du:1 + du + w]

    w_uu = win(ipad, 0, -1) - 2 * inv + win(ipad, 0, 1)
    w_vv = win(ipad, -1, 0) - 2 * inv + win(ipad, 1, 0)
    w_uu[:, :, [0, -1]] = 0.0
    w_vv[:, [0, -1], :] = 0.0
    hi, lo, ok = inv.clone(), inv.clone(), vpad[:, 1:-1, 1:-1].clone()
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            if dv or du:
                hi = torch.maximum(hi, win(ipad, dv, du))
                lo = torch.minimum(lo, win(ipad, dv, du))
                ok = torch.minimum(ok, win(vpad, dv, du))
    return torch.stack([w_uu, w_vv, hi, lo, ok], -1).reshape(b * h * w, 5)


def reproject_depth(
    depth_a: torch.Tensor,
    cams_a: Cameras,
    depth_b: torch.Tensor,
    cams_b: Cameras,
    *,
    mask_a: torch.Tensor | None = None,
    mask_b: torch.Tensor | None = None,
    rgb_a: torch.Tensor | None = None,
    rgb_b: torch.Tensor | None = None,
    scene_scale: float = 1.0,
    occlusion_tol: float = 0.01,
    discontinuity_tol: float = 0.05,
    interpolation: str = "quadratic",
    max_interp_error: float | None = 1e-3,
) -> ReprojectionResult:
    """Reproject view A's depth into view B and measure how well B's depth agrees.

    Pairs are batched: element ``k`` compares ``depth_a[k]`` seen by ``cams_a[k]`` with
    ``depth_b[k]`` seen by ``cams_b[k]``. The two views may have different intrinsics and image
    sizes. See the module docstring for the method.

    Args:
        depth_a: ``(B, H_a, W_a)`` (or ``(H, W)``) metric z-depth of view A, 0 = background.
        cams_a: ``B`` (or 1) cameras of size ``W_a x H_a``.
        depth_b: ``(B, H_b, W_b)`` metric z-depth of view B, 0 = background.
        cams_b: ``B`` (or 1) cameras of size ``W_b x H_b``.
        mask_a, mask_b: ``(B, H, W)`` bool object masks, ANDed with ``depth > 0``
            (default: ``depth > 0`` alone).
        rgb_a, rgb_b: ``(B, H, W, 3)`` colour in ``[0, 1]`` (both or neither).
        scene_scale: the scene's length scale (e.g. the object's bounding radius); depth errors
            are divided by it and ``occlusion_tol`` is relative to it.
        occlusion_tol: a point is visible in B when ``|z_B - z_pred| <= occlusion_tol * scene_scale``.
        discontinuity_tol: a 2 x 2 block of B is continuous when
            ``max(1/z) / min(1/z) - 1 <= discontinuity_tol``.
        max_interp_error: skip points where B's depth map does not resolve the surface: the
            estimated interpolation error ``z^2 (|w_uu| + |w_vv|) / 8`` (second differences of
            ``w = 1/z`` around the block, which must have a valid 4 x 4 support) exceeds this
            fraction of ``scene_scale``. ``None`` tests every continuous block.
        interpolation: ``"quadratic"`` (bilinear in ``1/z`` plus the limited curvature term of
            the module docstring) or ``"bilinear"`` (plain bilinear in ``1/z``); both are exact on
            planar facets.

    Returns:
        :class:`ReprojectionResult` with the per-point errors of the visible points.
    """
    if not scene_scale > 0:
        raise ValueError(f"scene_scale must be positive, got {scene_scale}")
    if interpolation not in ("bilinear", "quadratic"):
        raise ValueError(f"interpolation must be 'bilinear' or 'quadratic', got {interpolation!r}")
    if (rgb_a is None) != (rgb_b is None):
        raise ValueError("give both rgb_a and rgb_b, or neither")
    depth_a = _batched(depth_a, "depth_a").double()
    depth_b = _batched(depth_b, "depth_b").to(depth_a.device).double()
    b = depth_a.shape[0]
    if depth_b.shape[0] != b:
        raise ValueError(f"depth_a has {b} maps but depth_b has {depth_b.shape[0]}")
    h_a, w_a = depth_a.shape[-2:]
    h_b, w_b = depth_b.shape[-2:]
    if (cams_a.width, cams_a.height) != (w_a, h_a) or (cams_b.width, cams_b.height) != (w_b, h_b):
        raise ValueError(f"camera sizes {cams_a.width}x{cams_a.height}, {cams_b.width}x{cams_b.height} do not "
                         f"match the depth maps {w_a}x{h_a}, {w_b}x{h_b}")
    if h_b < 2 or w_b < 2:
        raise ValueError("view B must be at least 2 x 2 pixels for bilinear sampling")
    device = depth_a.device
    K_a, c2w_a = (t.to(device) for t in _expand_cameras(cams_a, b, "cams_a"))
    K_b, c2w_b = (t.to(device) for t in _expand_cameras(cams_b, b, "cams_b"))

    def valid_of(depth: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        v = torch.isfinite(depth) & (depth > 0)
        return v if mask is None else v & _batched(mask, "mask").to(device=device, dtype=torch.bool)

    valid_a = valid_of(depth_a, mask_a)
    valid_b = valid_of(depth_b, mask_b)

    # --- A: pixels -> camera-frame points (Kornia, our K) -> B's camera frame
    pts_a_all = depth_to_3d_v2(torch.where(valid_a, depth_a, 0.0), K_a)  # (B, H, W, 3)
    bi, vi, ui = valid_a.nonzero(as_tuple=True)
    pts_a = pts_a_all[bi, vi, ui]  # (N0, 3)
    b_from_a = invert_pose(c2w_b) @ c2w_a  # (B, 4, 4)
    pts_b = torch.einsum("nij,nj->ni", b_from_a[bi, :3, :3], pts_a) + b_from_a[bi, :3, 3]
    z_pred = pts_b[:, 2]

    in_front = z_pred > 1e-9 * scene_scale
    uv = project_points(pts_b, K_b[bi])  # (N0, 2); rows behind B are discarded below
    u, v = uv[:, 0], uv[:, 1]
    in_frame = in_front & (u >= 0) & (u <= w_b - 1) & (v >= 0) & (v <= h_b - 1)

    # --- the 2 x 2 block of B around (u, v), gathered by flat index; the last column / row
    # uses the block to its left / above
    u0 = torch.where(in_frame, u, 0.0).floor().clamp(0, w_b - 2)
    v0 = torch.where(in_frame, v, 0.0).floor().clamp(0, h_b - 2)
    fu, fv = torch.where(in_frame, u - u0, 0.0), torch.where(in_frame, v - v0, 0.0)
    base = (bi * h_b + v0.long()) * w_b + u0.long()
    block = base[:, None] + torch.tensor([0, 1, w_b, w_b + 1], device=device)  # (N0, 4): (0,0) (1,0) (0,1) (1,1)
    weights = torch.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], -1)
    inv_b = torch.where(valid_b, 1.0 / depth_b.clamp_min(1e-300), 0.0)
    inv = inv_b.reshape(-1)[block]
    ok = valid_b.reshape(-1)[block].all(-1)
    continuous = inv.amax(-1) <= inv.amin(-1) * (1.0 + discontinuity_tol)
    usable = in_frame & ok & continuous
    w_sampled = (weights * inv).sum(-1)
    f = _curvature_features(inv_b, valid_b)[block]  # (N0, 4, 5)
    # the 4 x 4 pixels around the block are valid and continuous
    ok_q = (f[..., 4] > 0.5).all(-1) & (f[..., 2].amax(-1) <= f[..., 3].amin(-1) * (1.0 + discontinuity_tol) ** 2)
    if interpolation == "quadratic":
        # w - bilinear = -fu (1 - fu) w_uu / 2 - fv (1 - fv) w_vv / 2 for quadratic w; used only where
        # ok_q, limited by minmod (see module doc)
        corr = -0.5 * fu * (1 - fu) * _minmod(f[..., 0]) - 0.5 * fv * (1 - fv) * _minmod(f[..., 1])
        w_sampled = w_sampled + torch.where(ok_q, corr, 0.0)
    if max_interp_error is not None:
        # Only test where B's depth map resolves the surface: the bilinear error bound
        # (|w_uu| + |w_vv|) / 8 in inverse depth, times z^2, must be small against the tolerance.
        # Thin curved parts a few pixels wide (chair legs at 64 px) cannot be checked to 1e-3.
        w_mean = inv.mean(-1).clamp_min(1e-300)
        bound = (f[..., 0].abs() + f[..., 1].abs()).amax(-1) / 8.0 / (w_mean * w_mean)
        # (planes have zero second differences at any slope; jumps and creases have large ones)
        support = (f[..., 4] > 0.5).all(-1)
        usable = usable & support & (bound <= max_interp_error * scene_scale)
    z_sampled = 1.0 / torch.where(usable, w_sampled, 1.0)

    depth_err = (z_sampled - z_pred).abs()
    visible = usable & (depth_err <= occlusion_tol * scene_scale)

    # --- forward-backward: B's sampled depth at (u, v) -> A's frame -> A's image
    sel = visible.nonzero(as_tuple=True)[0]
    bs = bi[sel]
    q_b = unproject_points(uv[sel], z_sampled[sel, None], K_b[bs])  # (N, 3) in B's frame
    a_from_b = invert_pose(b_from_a)
    q_a = torch.einsum("nij,nj->ni", a_from_b[bs, :3, :3], q_b) + a_from_b[bs, :3, 3]
    back = project_points(q_a, K_a[bs])
    pix_a = torch.stack([ui[sel], vi[sel]], -1).to(back.dtype)
    reproj = (back - pix_a).norm(dim=-1)

    color = None
    if rgb_a is not None and rgb_b is not None:
        ra = rgb_a.to(device).double().reshape(b, h_a, w_a, -1)[..., :3]
        rb = rgb_b.to(device).double().reshape(b * h_b * w_b, -1)[:, :3]
        cb = (weights[sel, :, None] * rb[block[sel]]).sum(1)
        color = (ra[bs, vi[sel], ui[sel]] - cb).abs().mean(-1)

    return ReprojectionResult(
        reprojection_px=reproj,
        depth_rel=depth_err[sel] / scene_scale,
        color_diff=color,
        pixels_a=pix_a,
        pixels_b=uv[sel],
        batch_index=bs,
        valid_per_pair=torch.bincount(bi, minlength=b),
        in_view_per_pair=torch.bincount(bi[usable], minlength=b),
        scene_scale=float(scene_scale),
    )

# ---------------------------------------------------------------------------------------------
# pairs of views
# ---------------------------------------------------------------------------------------------
def overlapping_pairs(cameras: Cameras, max_angle_deg: float = 90.0) -> list[tuple[int, int]]:
    """All pairs ``(i, j)``, ``i < j``, whose optical axes are less than ``max_angle_deg`` apart."""
    axes = cameras.optical_axes.double()
    cos = axes @ axes.T
    limit = math.cos(math.radians(max_angle_deg))
    n = len(cameras)
    return [(i, j) for i in range(n) for j in range(i + 1, n) if float(cos[i, j]) > limit]


def sample_pairs(cameras: Cameras, n: int, generator: torch.Generator | None = None,
                 max_angle_deg: float = 90.0) -> list[tuple[int, int]]:
    """``n`` distinct random overlapping pairs (all of them when there are fewer)."""
    candidates = overlapping_pairs(cameras, max_angle_deg)
    if len(candidates) <= n:
        return candidates
    order = torch.randperm(len(candidates), generator=generator)[:n].tolist()
    return [candidates[k] for k in order]


def reproject_pairs(
    depth: torch.Tensor,
    cameras: Cameras,
    pairs: Sequence[tuple[int, int]],
    *,
    mask: torch.Tensor | None = None,
    rgb: torch.Tensor | None = None,
    both_ways: bool = True,
    **kwargs: Any,
) -> ReprojectionResult:
    """:func:`reproject_depth` over pairs of views of one set, pooled.

    Args:
        depth: ``(V, H, W)`` depth of ``V`` views, 0 = background.
        cameras: ``V`` cameras.
        pairs: ``(i, j)`` view indices; ``i -> j`` (and ``j -> i`` with ``both_ways``).
        mask, rgb: ``(V, H, W)`` / ``(V, H, W, 3)``, optional.
        **kwargs: passed to :func:`reproject_depth` (``scene_scale``, tolerances).

    Returns:
        The pooled result; ``batch_index`` counts directed pairs in order.
    """
    directed = [tuple(p) for p in pairs]
    if both_ways:
        directed += [(j, i) for i, j in pairs]
    if not directed:
        raise ValueError("no pairs to check")
    ia = torch.tensor([p[0] for p in directed])
    ib = torch.tensor([p[1] for p in directed])

    def take(t: torch.Tensor | None, idx: torch.Tensor) -> torch.Tensor | None:
        return None if t is None else t[idx.to(t.device)]

    cams_a = Cameras(cameras.intrinsics[ia], cameras.c2w[ia])
    cams_b = Cameras(cameras.intrinsics[ib], cameras.c2w[ib])
    return reproject_depth(depth[ia.to(depth.device)], cams_a, depth[ib.to(depth.device)], cams_b,
                           mask_a=take(mask, ia), mask_b=take(mask, ib),
                           rgb_a=take(rgb, ia), rgb_b=take(rgb, ib), **kwargs)
