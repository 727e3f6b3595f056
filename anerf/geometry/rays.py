"""Rays from pinhole cameras: full images, pixel subsets, GRAF-style patches, NDC.

A ray is ``x(t) = origin + t * direction`` with a **unit** direction, so ``t`` is the
Euclidean distance from the camera centre. Each ray also carries ``z_scale``, the cosine
between its direction and the camera's optical axis: the camera z-depth of ``x(t)`` is
``t * z_scale`` (convert a depth map to distances with ``t = depth / z_scale``).

Pixel coordinates follow :mod:`anerf.geometry.cameras`: pixel ``(i, j)`` has its centre at
``(u, v) = (i, j)``. Patch grids are in ``grid_sample``'s normalised coordinates with
``align_corners=True``, where ``-1`` and ``+1`` are the centres of the first and last pixels,
so ``u = (g + 1) / 2 * (W - 1)`` -- the same pixel-centre convention.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch
import torch.nn.functional as F
from kornia.geometry.camera import unproject_points

from anerf.geometry.cameras import Cameras, Intrinsics
from .random import rand

__all__ = [
    "RayBundle",
    "pixel_grid",
    "random_pixels",
    "rays_from_intrinsics",
    "rays_from_cameras",
    "sample_patch_grid",
    "patch_grid_to_pixels",
    "patch_grid_for_size",
    "sample_image_patches",
    "sample_image_pixels",
    "ndc_rays",
]


@dataclass
class RayBundle:
    """A batch of rays; every field shares the leading shape ``(...)``.

    Attributes:
        origins: ``(..., 3)`` ray origins (world).
        directions: ``(..., 3)`` unit directions (world).
        z_scale: ``(...,)`` ``direction . optical_axis``; camera z-depth = ``t * z_scale``; ``None`` for rays
            that no camera made (a renderer's batch needs origins, directions and bounds only).
        pixels: ``(..., 2)`` pixel coordinates ``(u, v)`` the rays pass through, or ``None``.
        near, far: ``(...,)`` ray-parameter bounds, or ``None`` until set.
    """

    origins: torch.Tensor
    directions: torch.Tensor
    z_scale: torch.Tensor | None = None
    pixels: torch.Tensor | None = None
    near: torch.Tensor | None = None
    far: torch.Tensor | None = None

    @property
    def shape(self) -> torch.Size:
        return self.origins.shape[:-1]

    def _map(self, fn) -> "RayBundle":
        # Apply fn to every tensor field; vector fields keep their trailing dim.
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None:
                out[f.name] = None
            elif f.name in ("origins", "directions", "pixels"):
                out[f.name] = fn(value, True)
            else:
                out[f.name] = fn(value, False)
        return RayBundle(**out)

    def reshape(self, *shape: int) -> "RayBundle":
        return self._map(lambda t, vec: t.reshape(*shape, t.shape[-1]) if vec else t.reshape(*shape))

    def flatten(self) -> "RayBundle":
        """All rays in one dimension ``(R,)``."""
        return self.reshape(-1)

    def __getitem__(self, index) -> "RayBundle":
        return self._map(lambda t, vec: t[index])

    def __len__(self) -> int:
        return self.origins.shape[0]

    def to(self, *args, **kwargs) -> "RayBundle":
        return self._map(lambda t, vec: t.to(*args, **kwargs))

    def with_bounds(self, near: torch.Tensor, far: torch.Tensor) -> "RayBundle":
        return replace(self, near=near, far=far)

    def points_at(self, t: torch.Tensor) -> torch.Tensor:
        """Points along the rays: ``t (..., S)`` -> ``(..., S, 3)``."""
        return self.origins[..., None, :] + t[..., None] * self.directions[..., None, :]


def pixel_grid(
    height: int, width: int, dtype: torch.dtype | None = None, device: torch.device | str | None = None
) -> torch.Tensor:
    """Centres of all pixels, row-major (pixel ``j * W + i`` is ``(i, j)``).

    Returns:
        ``(H * W, 2)`` pixel coordinates ``(u, v)``.
    """
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype or torch.get_default_dtype(), device=device),
        torch.arange(width, dtype=dtype or torch.get_default_dtype(), device=device),
        indexing="ij",
    )
    return torch.stack([u, v], -1).reshape(-1, 2)


def random_pixels(
    batch: int,
    n: int,
    height: int,
    width: int,
    generator: torch.Generator | None = None,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """``n`` distinct random pixel centres per image (a subset of the image's pixels).

    Returns:
        ``(B, n, 2)`` integer-valued pixel coordinates ``(u, v)``.
    """
    total = height * width
    if n > total:
        raise ValueError(f"cannot draw {n} distinct pixels from a {width} x {height} image")
    # argsort of uniform keys gives an independent permutation per image in one batched call.
    keys = rand((batch, total), generator, device)
    index = keys.argsort(dim=-1)[:, :n]
    u = (index % width).to(dtype or torch.get_default_dtype())
    v = torch.div(index, width, rounding_mode="floor").to(u.dtype)
    return torch.stack([u, v], -1)


def rays_from_intrinsics(
    intrinsics: Intrinsics, c2w: torch.Tensor, pixels: torch.Tensor | None = None
) -> RayBundle:
    """Rays through pixel centres (or any sub-pixel positions) of pinhole cameras.

    Kornia's ``unproject_points`` maps pixels to camera-frame points at depth 1
    (``K^-1 [u, v, 1]``); those are rotated into the world and normalised.

    Args:
        intrinsics: batch ``B`` (or 1).
        c2w: ``(B, 4, 4)`` camera-to-world poses, OpenCV axes.
        pixels: ``(B, N, 2)`` or ``(N, 2)`` pixel coordinates; all pixel centres when ``None``
            (``N = H * W``, row-major).

    Returns:
        :class:`RayBundle` of shape ``(B, N)``.
    """
    if c2w.dim() == 2:
        c2w = c2w[None]
    b = c2w.shape[0]
    intrinsics = intrinsics.expand(b)
    if pixels is None:
        pixels = pixel_grid(intrinsics.height, intrinsics.width, dtype=c2w.dtype, device=c2w.device)
    if pixels.dim() == 2:
        pixels = pixels[None].expand(b, -1, -1)
    pixels = pixels.to(c2w.dtype)
    K = intrinsics.K.to(c2w.dtype)[:, None]  # (B, 1, 3, 3) broadcasts over rays
    ones = torch.ones_like(pixels[..., :1])
    dirs_cam = unproject_points(pixels, ones, K)  # (B, N, 3), z = 1
    norm = dirs_cam.norm(dim=-1, keepdim=True)
    rotation = c2w[:, None, :3, :3]
    directions = (rotation @ (dirs_cam / norm)[..., None])[..., 0]
    origins = c2w[:, None, :3, 3].expand_as(directions)
    return RayBundle(origins=origins, directions=directions, z_scale=(1.0 / norm)[..., 0], pixels=pixels)


def rays_from_cameras(cameras: Cameras, pixels: torch.Tensor | None = None) -> RayBundle:
    """:func:`rays_from_intrinsics` for a :class:`Cameras` batch; shape ``(B, N)``."""
    return rays_from_intrinsics(cameras.intrinsics, cameras.c2w, pixels)


def sample_patch_grid(
    batch: int,
    patch_size: int,
    min_scale: float = 0.25,
    max_scale: float = 1.0,
    random_shift: bool = True,
    generator: torch.Generator | None = None,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """GRAF-style sparse patches: a ``K x K`` grid with random scale and shift.

    A patch of scale ``s`` spans ``s`` of the image width and height (``s = 1``: the
    whole image at ``K x K`` samples; smaller ``s``: a zoomed-in, denser patch). The
    shift keeps the patch inside the image. Scale is uniform in ``[min_scale, max_scale]``.

    Returns:
        ``(B, K, K, 2)`` normalised coordinates ``(x, y)`` in ``[-1, 1]`` (``grid_sample``,
        ``align_corners=True``).
    """
    if not 0 < min_scale <= max_scale <= 1:
        raise ValueError(f"need 0 < min_scale <= max_scale <= 1, got {min_scale}, {max_scale}")
    if patch_size < 1:
        raise ValueError(f"patch_size must be >= 1, got {patch_size}")
    dtype = dtype or torch.get_default_dtype()
    base = torch.linspace(-1.0, 1.0, patch_size, dtype=dtype, device=device)
    y, x = torch.meshgrid(base, base, indexing="ij")
    grid = torch.stack([x, y], -1)[None]  # (1, K, K, 2)
    u = rand((batch, 3), generator, device, dtype)
    scale = (min_scale + (max_scale - min_scale) * u[:, 0])[:, None, None, None]
    if random_shift:
        offset = (1.0 - scale[..., 0]) * (2.0 * u[:, 1:] - 1.0)[:, None, :]  # (B, 1, 2)
        offset = offset[:, None]
    else:
        offset = torch.zeros(batch, 1, 1, 2, dtype=dtype, device=device)
    return grid * scale + offset


def patch_grid_to_pixels(grid: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """Normalised ``grid_sample`` coordinates (``align_corners=True``) -> pixel coordinates.

    Args:
        grid: ``(..., 2)`` in ``[-1, 1]``.

    Returns:
        ``(..., 2)`` pixel coordinates ``(u, v)``; ``-1 -> 0`` and ``+1 -> W - 1``.
    """
    size = torch.tensor([width - 1, height - 1], dtype=grid.dtype, device=grid.device)
    return (grid + 1.0) * 0.5 * size


def patch_grid_for_size(grid: torch.Tensor, from_size: tuple[int, int], to_size: tuple[int, int]) -> torch.Tensor:
    """The same image points in the normalised coordinates of the image resized to ``to_size``.

    Normalised coordinates (``align_corners=True``) run from the first to the last pixel centre, so they
    name different points at different sizes: a 32 px patch grid read from a 64 px image must move by half
    a 64 px pixel and shrink by 62 / 63. Per axis, ``u = (g + 1) (W - 1) / 2``, the resize maps
    ``u -> (u + 0.5) W' / W - 0.5`` (as :meth:`anerf.geometry.Intrinsics.resize`), and back to ``g'``.

    Args:
        grid: ``(..., 2)`` coordinates ``(x, y)`` over an image of ``from_size = (width, height)``.
        to_size: ``(width, height)`` of the image the grid samples instead.

    Returns:
        ``(..., 2)`` coordinates over the ``to_size`` image, pointing at the same image points.
    """
    src = torch.tensor(from_size, dtype=grid.dtype, device=grid.device)
    dst = torch.tensor(to_size, dtype=grid.dtype, device=grid.device)
    if bool((src < 2).any()) or bool((dst < 2).any()):
        raise ValueError(f"patch_grid_for_size needs images of at least 2 x 2 px, got {from_size} -> {to_size}")
    u = (grid + 1.0) * 0.5 * (src - 1.0)
    u = (u + 0.5) * (dst / src) - 0.5
    return 2.0 * u / (dst - 1.0) - 1.0


def sample_image_patches(images: torch.Tensor, grid: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
    """Real-image patches matching :func:`sample_patch_grid` rays.

    Args:
        images: ``(B, C, H, W)``.
        grid: ``(B, K, K, 2)`` from :func:`sample_patch_grid`.

    Returns:
        ``(B, C, K, K)``, bilinearly interpolated at exactly the pixels the rays pass through.
    """
    return F.grid_sample(images, grid.to(images.dtype), mode=mode, padding_mode="border", align_corners=True)


def sample_image_pixels(images: torch.Tensor, pixels: torch.Tensor) -> torch.Tensor:
    """Colours at integer pixel coordinates (e.g. from :func:`random_pixels`).

    Args:
        images: ``(B, C, H, W)``.
        pixels: ``(B, N, 2)`` integer-valued ``(u, v)``.

    Returns:
        ``(B, N, C)``.
    """
    b, c, h, w = images.shape
    index = (pixels[..., 1].long() * w + pixels[..., 0].long())  # (B, N)
    flat = images.reshape(b, c, h * w)
    return flat.gather(2, index[:, None].expand(b, c, -1)).transpose(1, 2)


def ndc_rays(rays: RayBundle, intrinsics: Intrinsics, near: float = 1.0) -> RayBundle:
    """Map rays to normalised device coordinates for forward-facing scenes (NeRF's NDC).

    Written for OpenCV axes: the reference camera sits at the world origin looking along
    **+z** (after LLFF recentring the average camera is the identity). A point ``p`` maps to
    ``(a p_x / p_z + s_x, b p_y / p_z + s_y, 1 - 2 near / p_z)`` with ``a = 2 f_x / W``,
    ``b = 2 f_y / H`` and ``s`` the principal-point offset (``(cx - (W - 1) / 2) / (W / 2)``),
    so ``p_z = near`` maps to ``-1`` and infinity to ``+1``. Rays are first moved to start on
    the ``z = near`` plane; the NDC ray is ``o' + t' d'`` with ``t'`` in ``[0, 1)`` covering
    ``[near, inf)``. Equals NeRF's OpenGL formula with its y and z axes flipped.

    Args:
        rays: shape ``(B, N)`` or ``(N,)``, world rays (need not be unit).
        intrinsics: the reference intrinsics (batch 1 or matching ``B``).
        near: the near plane in world units.

    Returns:
        :class:`RayBundle` with NDC origins and (non-unit) directions; ``near = 0``, ``far = 1``.
        ``z_scale`` is carried over unchanged.
    """
    o, d = rays.origins, rays.directions
    # Move origins to the near plane; rays parallel to it (d_z = 0) cannot be mapped.
    t_near = (near - o[..., 2]) / d[..., 2]
    o = o + t_near[..., None] * d
    fx, fy = intrinsics.fx.to(o.dtype), intrinsics.fy.to(o.dtype)
    cx, cy = intrinsics.cx.to(o.dtype), intrinsics.cy.to(o.dtype)
    w, h = intrinsics.width, intrinsics.height
    if o.dim() == 2:
        if len(intrinsics) != 1:
            raise ValueError("unbatched rays (N, 3) need a single reference intrinsics")
        view = lambda t: t.reshape(())  # noqa: E731
    else:  # per-camera values broadcast over the ray dimensions of (B, N, ...)
        view = lambda t: t.reshape(-1, *([1] * (o.dim() - 2)))  # noqa: E731
    a, b = view(2.0 * fx / w), view(2.0 * fy / h)
    sx, sy = view((cx - (w - 1) / 2.0) / (w / 2.0)), view((cy - (h - 1) / 2.0) / (h / 2.0))
    ox, oy, oz = o.unbind(-1)
    dx, dy, dz = d.unbind(-1)
    o_ndc = torch.stack([a * ox / oz + sx, b * oy / oz + sy, 1.0 - 2.0 * near / oz], -1)
    d_ndc = torch.stack([a * (dx / dz - ox / oz), b * (dy / dz - oy / oz), 2.0 * near / oz], -1)
    zeros = torch.zeros_like(oz)
    return RayBundle(o_ndc, d_ndc, rays.z_scale, rays.pixels, near=zeros, far=zeros + 1.0)
