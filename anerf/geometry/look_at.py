"""Look-at camera poses that stay finite at the poles."""

from __future__ import annotations

import torch

from anerf.geometry.conventions import opencv_to_opengl

__all__ = ["look_at"]

# |forward x up| below this (both unit vectors) means the up vector is unusable.
_PARALLEL_EPS = 1e-6


def look_at(
    eye: torch.Tensor,
    target: torch.Tensor | None = None,
    up: torch.Tensor | tuple[float, float, float] = (0.0, 0.0, 1.0),
    convention: str = "opencv",
) -> torch.Tensor:
    """Camera-to-world poses of cameras at ``eye`` looking at ``target``.

    The camera's image "up" (its -y axis in OpenCV axes) is the projection of ``up`` onto the
    image plane. When ``up`` is (nearly) parallel to the viewing direction -- a camera at a
    pole looking at the centre -- the world axis least aligned with the viewing direction is
    used instead, so the result is always finite and orthonormal.

    Args:
        eye: ``(..., 3)`` camera centres.
        target: ``(..., 3)`` or ``(3,)`` points looked at; the origin when ``None``.
        up: ``(..., 3)`` or ``(3,)`` world up vector (z up by default, as Blender).
        convention: ``"opencv"`` (x right, y down, z forward; anerf's own) or ``"opengl"``
            (x right, y up, z back; Blender / pyrender).

    Returns:
        ``(..., 4, 4)`` camera-to-world poses.

    Raises:
        ValueError: if any ``eye`` equals its ``target``, or ``up`` is zero.
    """
    if convention not in ("opencv", "opengl"):
        raise ValueError(f"convention must be 'opencv' or 'opengl', got {convention!r}")
    eye = torch.as_tensor(eye)
    if not eye.is_floating_point():
        eye = eye.to(torch.get_default_dtype())
    target = torch.zeros(3, dtype=eye.dtype, device=eye.device) if target is None else torch.as_tensor(
        target, dtype=eye.dtype, device=eye.device)
    up = torch.as_tensor(up, dtype=eye.dtype, device=eye.device)
    eye, target, up = torch.broadcast_tensors(eye, target, up)

    forward = target - eye
    dist = forward.norm(dim=-1, keepdim=True)
    scale = torch.maximum(eye.norm(dim=-1, keepdim=True), target.norm(dim=-1, keepdim=True)).clamp_min(1.0)
    if (dist <= torch.finfo(eye.dtype).eps * scale).any():
        raise ValueError("look_at: eye and target coincide, the viewing direction is undefined")
    up_norm = up.norm(dim=-1, keepdim=True)
    if (up_norm == 0).any():
        raise ValueError("look_at: the up vector is zero")
    forward = forward / dist
    up = up / up_norm

    right = torch.linalg.cross(forward, up, dim=-1)
    degenerate = right.norm(dim=-1, keepdim=True) < _PARALLEL_EPS
    if degenerate.any():
        # Fallback up: the world axis least aligned with the viewing direction.
        axis = forward.abs().argmin(dim=-1)
        fallback = torch.nn.functional.one_hot(axis, 3).to(eye.dtype)
        right = torch.where(degenerate, torch.linalg.cross(forward, fallback, dim=-1), right)
    right = right / right.norm(dim=-1, keepdim=True)
    down = torch.linalg.cross(forward, right, dim=-1)  # unit: forward and right are orthonormal

    c2w = torch.zeros(*eye.shape[:-1], 4, 4, dtype=eye.dtype, device=eye.device)
    c2w[..., :3, 0] = right
    c2w[..., :3, 1] = down
    c2w[..., :3, 2] = forward
    c2w[..., :3, 3] = eye
    c2w[..., 3, 3] = 1.0
    return opencv_to_opengl(c2w) if convention == "opengl" else c2w
