"""3D consistency of a generator: does one sample, rendered from two poses, show the same scene?

A 3D-aware generator renders colour and depth of a sample (fixed latent code) from camera A
and from camera B. If the sample is a consistent 3D scene, each pixel of A, moved to where its
depth puts it in B, shows the same colour there -- up to view-dependent shading, which the
measure does not separate from inconsistency.

:func:`warp_consistency` is a forward warp A -> B built on
:func:`anerf.eval.multiview.reproject_depth` (which does the unprojection with A's depth and
intrinsics, the move into B's frame, the projection with B's intrinsics, and B's depth read in
``1 / z`` over the continuous 2 x 2 block around the projected point). On top of that it

* keeps a pixel when it lands inside B on an all-valid, continuous block and B's depth agrees
  with the warped point's depth within ``depth_tolerance`` *relative* to that depth (the
  occlusion test: a point hidden behind something else in B is skipped, not counted as an
  error; the scale-free tolerance suits generators whose scene scale is not known);
* masks A's (and optionally B's) pixels of low opacity (background, where the depth of a
  radiance field is meaningless);
* samples B's colour bilinearly at the projected position and reports the L1 (mean absolute
  difference over pixels and channels), MSE and PSNR over the kept pixels, and the kept
  fraction.

Depth is metric z-depth along the camera axis (a renderer's distance along unit rays times the
ray's ``z_scale``), images ``(B, H, W, 3)`` channels last, cameras in the OpenCV convention of
:mod:`anerf.geometry`. All geometry and errors are computed in float64.
"""

from __future__ import annotations

import math
from typing import Any
from pathlib import Path

import torch
from kornia.geometry.camera import unproject_points

from anerf.eval.multiview import reproject_depth
from anerf.geometry.cameras import Cameras
from anerf.geometry.conventions import invert_pose

__all__ = ["warp_consistency", "real_render_consistency"]


def _check_image(x: torch.Tensor, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a tensor, got {type(x).__name__}")
    if x.dim() == 3:
        x = x[None]
    if x.dim() != 4 or x.shape[-1] not in (3, 4):  # RGB, or RGBA whose alpha is ignored
        raise ValueError(f"{name} must be (B, H, W, 3) channels last, got shape {tuple(x.shape)}")
    return x[..., :3]


def _check_map(x: torch.Tensor | None, name: str, shape: tuple[int, ...]) -> torch.Tensor | None:
    if x is None:
        return None
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a tensor, got {type(x).__name__}")
    if x.dim() == len(shape) + 1 and x.shape[-1] == 1:
        x = x[..., 0]
    if x.dim() == len(shape) - 1:
        x = x[None]
    if tuple(x.shape) != shape:
        raise ValueError(f"{name} has shape {tuple(x.shape)}, expected {shape}")
    return x


def _bilinear(img: torch.Tensor, batch: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """``img (B, H, W, C)`` sampled at sub-pixel ``uv (N, 2)`` of images ``batch (N,)``, pixel
    centres at integers; ``uv`` inside ``[0, W-1] x [0, H-1]``. The last column / row uses the
    block to its left / above (same value), as :func:`reproject_depth` does."""
    b, h, w, c = img.shape
    u, v = uv[:, 0], uv[:, 1]
    u0 = u.floor().clamp(0, w - 2)
    v0 = v.floor().clamp(0, h - 2)
    fu, fv = (u - u0)[:, None], (v - v0)[:, None]
    flat = img.reshape(b * h * w, c)
    base = (batch * h + v0.long()) * w + u0.long()
    return ((1 - fu) * (1 - fv) * flat[base] + fu * (1 - fv) * flat[base + 1]
            + (1 - fu) * fv * flat[base + w] + fu * fv * flat[base + w + 1])


def _psnr(mse: torch.Tensor) -> torch.Tensor:
    return torch.where(mse > 0, -10.0 * torch.log10(mse.clamp_min(1e-300)), torch.full_like(mse, math.inf))


def warp_consistency(
    rgb_a: torch.Tensor,
    depth_a: torch.Tensor,
    cams_a: Cameras,
    rgb_b: torch.Tensor,
    depth_b: torch.Tensor,
    cams_b: Cameras,
    *,
    depth_tolerance: float = 0.02,
    opacity_a: torch.Tensor | None = None,
    opacity_b: torch.Tensor | None = None,
    opacity_threshold: float = 0.5,
    discontinuity_tol: float = 0.05,
) -> dict[str, Any]:
    """Photometric error of view A warped into view B with A's depth, over the pixels both see.

    Pairs are batched: element ``k`` compares ``rgb_a[k]`` (seen by ``cams_a[k]``) with
    ``rgb_b[k]`` (``cams_b[k]``); a single camera broadcasts. The two views may differ in
    intrinsics and size.

    Args:
        rgb_a: ``(B, H_a, W_a, 3)`` colour of view A in ``[0, 1]``.
        depth_a: ``(B, H_a, W_a)`` z-depth of view A; ``<= 0`` or non-finite = no surface.
        cams_a: ``B`` (or 1) cameras of size ``W_a x H_a``.
        rgb_b, depth_b, cams_b: the same for view B.
        depth_tolerance: a warped pixel is kept when ``|z_B - z| <= depth_tolerance * z``, with
            ``z`` its depth in B's frame and ``z_B`` B's depth there (occlusion test).
        opacity_a, opacity_b: ``(B, H, W)`` (or ``(B, H, W, 1)``) accumulated opacity; pixels
            at or below ``opacity_threshold`` are treated as background (A's are not warped,
            B's make the 2 x 2 block around a projected point unusable).
        opacity_threshold: see above.
        discontinuity_tol: B's 2 x 2 block must have ``max(1/z) / min(1/z) - 1`` below this
            (no interpolation across depth edges), see :func:`reproject_depth`.

    Returns:
        dict with (pooled over the batch, floats) ``l1`` (mean absolute difference over kept
        pixels and RGB channels), ``mse``, ``psnr`` (dB, peak 1; ``inf`` for 0 error),
        ``valid_fraction`` (kept over A's foreground pixels), ``num_valid``, ``num_foreground``,
        ``median_depth_rel`` (median ``|z_B - z| / z`` of kept pixels); per pair ``(B,)``
        float64 tensors ``l1_per_pair``, ``psnr_per_pair``, ``valid_fraction_per_pair``;
        and ``valid_mask``, the ``(B, H_a, W_a)`` bool map of kept A pixels. Statistics over no
        pixels are NaN.
    """
    if not (depth_tolerance > 0 and math.isfinite(depth_tolerance)):
        raise ValueError(f"depth_tolerance must be positive and finite, got {depth_tolerance}")
    rgb_a = _check_image(rgb_a, "rgb_a")
    rgb_b = _check_image(rgb_b, "rgb_b")
    b, h_a, w_a = rgb_a.shape[:3]
    h_b, w_b = rgb_b.shape[1:3]
    if rgb_b.shape[0] != b:
        raise ValueError(f"rgb_a has {b} images but rgb_b has {rgb_b.shape[0]}")
    depth_a = _check_map(depth_a, "depth_a", (b, h_a, w_a))
    depth_b = _check_map(depth_b, "depth_b", (b, h_b, w_b))
    opacity_a = _check_map(opacity_a, "opacity_a", (b, h_a, w_a))
    opacity_b = _check_map(opacity_b, "opacity_b", (b, h_b, w_b))
    device = depth_a.device

    def foreground(depth: torch.Tensor, opacity: torch.Tensor | None) -> torch.Tensor:
        fg = torch.isfinite(depth) & (depth > 0)
        if opacity is not None:
            fg &= opacity.to(device) > opacity_threshold
        return fg

    fg_a = foreground(depth_a, opacity_a)
    fg_b = foreground(depth_b.to(device), opacity_b)
    # the geometry and block selection of reproject_depth; its absolute occlusion test is
    # switched off (infinite tolerance) and replaced by the relative one below
    res = reproject_depth(depth_a, cams_a, depth_b, cams_b, mask_a=fg_a, mask_b=fg_b,
                          scene_scale=1.0, occlusion_tol=math.inf, discontinuity_tol=discontinuity_tol,
                          interpolation="bilinear", max_interp_error=None)
    bi = res.batch_index
    pix_a = res.pixels_a.long()
    ui, vi = pix_a[:, 0], pix_a[:, 1]

    # the point's depth in B's frame: A's pixel unprojected with its depth, moved into B
    K_a = cams_a.intrinsics.K.double().to(device).expand(b, 3, 3)
    c2w_a = cams_a.c2w.double().to(device).expand(b, 4, 4)
    c2w_b = cams_b.c2w.double().to(device).expand(b, 4, 4)
    b_from_a = invert_pose(c2w_b) @ c2w_a
    z_a = depth_a.double()[bi, vi, ui]
    p_a = unproject_points(res.pixels_a.double(), z_a[:, None], K_a[bi])
    z = (b_from_a[bi, 2, :3] * p_a).sum(-1) + b_from_a[bi, 2, 3]
    # res.depth_rel is |z_B - z| in scene units (scene_scale 1)
    rel = res.depth_rel / z
    keep = rel <= depth_tolerance

    bk, uvb = bi[keep], res.pixels_b[keep]
    col_a = rgb_a.to(device).double()[bk, vi[keep], ui[keep]]
    col_b = _bilinear(rgb_b.to(device).double(), bk, uvb)
    diff = col_a - col_b
    abs_err = diff.abs().mean(-1)  # (N,)
    sq_err = (diff * diff).mean(-1)

    n_fg = fg_a.flatten(1).sum(1)  # (B,)
    n_keep = torch.bincount(bk, minlength=b)
    l1_sum = torch.zeros(b, dtype=torch.float64, device=device).index_add_(0, bk, abs_err)
    sq_sum = torch.zeros(b, dtype=torch.float64, device=device).index_add_(0, bk, sq_err)
    nan = torch.full((b,), math.nan, dtype=torch.float64, device=device)
    has = n_keep > 0
    l1_pp = torch.where(has, l1_sum / n_keep.clamp_min(1), nan)
    mse_pp = torch.where(has, sq_sum / n_keep.clamp_min(1), nan)
    frac_pp = torch.where(n_fg > 0, n_keep.double() / n_fg.clamp_min(1), nan)

    total = int(n_keep.sum())
    mse = float(sq_err.mean()) if total else math.nan
    mask = torch.zeros(b, h_a, w_a, dtype=torch.bool, device=device)
    mask[bk, vi[keep], ui[keep]] = True
    return {
        "l1": float(abs_err.mean()) if total else math.nan,
        "mse": mse,
        "psnr": float(_psnr(torch.tensor(mse, dtype=torch.float64))) if total else math.nan,
        "valid_fraction": total / int(n_fg.sum()) if int(n_fg.sum()) else math.nan,
        "num_valid": total,
        "num_foreground": int(n_fg.sum()),
        "median_depth_rel": float(rel[keep].median()) if total else math.nan,
        "l1_per_pair": l1_pp,
        "psnr_per_pair": torch.where(has, _psnr(mse_pp), nan),
        "valid_fraction_per_pair": frac_pp,
        "valid_mask": mask,
    }


def real_render_consistency(
    prepared: str | Path,
    resolution: int,
    n: int = 16,
    delta_deg: float = 15.0,
    supersample: int | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """The warp consistency of the *real* objects, measured as a generator's is: the reference for its target.

    A sharp object of thin parts at a few dozen pixels loses colour to resampling when warped from
    one view to the next, so even the meshes a collection was rendered from score below a blurred
    or foggy generator. This renders ``n`` of a prepared collection's objects with the project's
    renderer (world-fixed lights, as ``anerf prepare`` renders) from one of their own train poses
    and from that pose turned ``delta_deg`` in azimuth about the pose prior's target (the pair
    :func:`anerf.eval.model_metrics.generator_consistency` renders a generator from), at
    ``resolution`` like the training images: colour and coverage rendered ``supersample`` times
    larger and area-reduced (default: the stored size over ``resolution``, the reduction the
    training images had), z-depth at the pixel centres. Then :func:`warp_consistency` with the
    coverage as opacity. Needs headless OpenGL (pyrender), unlike the rest of this module.

    Returns:
        ``{"psnr", "l1", "valid_fraction", "objects", "delta_deg", "supersample", "resolution"}``.
    """
    import json

    import torch.nn.functional as F

    from anerf.data.parsers import parse_blender
    from anerf.data.render.renderer import MeshRenderer
    from anerf.data.object_meshes import rebuild_object_mesh
    from anerf.geometry import Intrinsics, look_at, make_pose_sampler, pose_angles, spherical_to_cartesian

    root = Path(prepared)
    index = root / "index.json"
    folders = ([root / o["path"] for o in json.loads(index.read_text()).get("objects", [])] if index.is_file()
               else [root])
    gen = torch.Generator().manual_seed(seed)
    order = torch.randperm(len(folders), generator=gen).tolist()
    rgb, depth, alpha, cams = {"a": [], "b": []}, {"a": [], "b": []}, {"a": [], "b": []}, {"a": [], "b": []}
    used, intr = 0, None
    for i in order:
        if used >= n:
            break
        folder = folders[i]
        manifest = json.loads((folder / "manifest.json").read_text())
        mesh = rebuild_object_mesh(manifest, root)
        if isinstance(mesh, str):
            continue
        scene = parse_blender(folder / "transforms_train.json").available()
        ss = supersample or max(1, round(scene.width / resolution))
        fov = float(scene.cameras.intrinsics.fov_x[0])
        sampler = make_pose_sampler(manifest["sampler"]["name"], **manifest["sampler"].get("options", {}))
        target = torch.tensor(sampler.target, dtype=torch.float64)
        c2w = scene.cameras.c2w[int(torch.randint(len(scene), (1,), generator=gen))][None].double()
        az, el, r = pose_angles(c2w, target=tuple(sampler.target))
        eye = spherical_to_cartesian(az + math.radians(delta_deg), el, r) + target
        c2w_b = look_at(eye, target.expand_as(eye), up=torch.tensor(sampler.up, dtype=torch.float64))
        intr = Intrinsics.from_fov(fov, resolution, resolution)
        big = Intrinsics.from_fov(fov, resolution * ss, resolution * ss)
        poses = torch.cat([c2w, c2w_b]).float()  # both views in one render call per renderer
        with MeshRenderer(resolution * ss, resolution * ss, background="white") as renderer:
            renderer.set_mesh(mesh)
            hi = renderer.render(Cameras(big, poses))
        with MeshRenderer(resolution, resolution, background="white") as renderer:
            renderer.set_mesh(mesh)
            lo = renderer.render(Cameras(intr, poses))
        rgba = hi.rgba.float().permute(0, 3, 1, 2)
        if ss > 1:
            rgba = F.interpolate(rgba, size=(resolution, resolution), mode="area")
        for k, key in enumerate(("a", "b")):
            rgb[key].append(rgba[k:k + 1, :3].permute(0, 2, 3, 1))
            alpha[key].append(rgba[k:k + 1, 3])
            depth[key].append(lo.depth[k:k + 1].float())
            cams[key].append(poses[k:k + 1])
        used += 1
    if used == 0:
        raise ValueError(f"{root}: no object mesh could be rebuilt")
    cat = lambda d, k: torch.cat(d[k])  # noqa: E731
    rep = warp_consistency(cat(rgb, "a"), cat(depth, "a"), Cameras(intr, cat(cams, "a")),
                           cat(rgb, "b"), cat(depth, "b"), Cameras(intr, cat(cams, "b")),
                           opacity_a=cat(alpha, "a"), opacity_b=cat(alpha, "b"))
    return {"psnr": float(rep["psnr"]), "l1": float(rep["l1"]), "valid_fraction": float(rep["valid_fraction"]),
            "objects": used, "delta_deg": delta_deg, "supersample": ss, "resolution": resolution}
