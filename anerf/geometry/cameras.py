"""Batched pinhole cameras: intrinsics and camera-to-world poses.

Pixel convention (OpenCV / Kornia): the centre of the pixel in column ``i``, row ``j`` is at
``(u, v) = (i, j)``; a centred principal point is ``cx = (W - 1) / 2, cy = (H - 1) / 2``.
Formats that put pixel centres at half-integers (nerfstudio's ``cx, cy``, OpenGL windows,
pyrender) are converted at the edge with ``cx_ours = cx_theirs - 0.5``.

Resizing an image by ``s`` maps ``f -> s f`` and ``c -> s (c + 0.5) - 0.5`` (pixel *edges*
scale, pixel centres do not). Kornia's ``PinholeCamera.scale`` multiplies ``c`` by ``s``
instead (kornia issue #4263), which is off by ``(s - 1) / 2`` px; we therefore implement
resizing ourselves and only hand finished matrices to Kornia.

Camera axes are OpenCV's (x right, y down, z forward); poses are camera-to-world
``(B, 4, 4)``. See :mod:`anerf.geometry.conventions`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import torch
from kornia.geometry.camera import PinholeCamera, project_points
from kornia.geometry.linalg import transform_points

from anerf.geometry.conventions import invert_pose

__all__ = ["Intrinsics", "Cameras", "focal_from_fov", "fov_from_focal", "pixel_footprint"]


def focal_from_fov(fov: torch.Tensor | float, size: int | float) -> torch.Tensor | float:
    """Focal length in pixels for a full field of view ``fov`` (radians) across ``size`` pixels.

    ``f = (size / 2) / tan(fov / 2)``: the field of view spans the image *edges*.
    """
    if isinstance(fov, torch.Tensor):
        return (size / 2.0) / torch.tan(fov / 2.0)
    return (size / 2.0) / math.tan(fov / 2.0)


def fov_from_focal(focal: torch.Tensor | float, size: int | float) -> torch.Tensor | float:
    """Full field of view (radians) across ``size`` pixels for focal length ``focal`` (pixels)."""
    if isinstance(focal, torch.Tensor):
        return 2.0 * torch.atan((size / 2.0) / focal)
    return 2.0 * math.atan((size / 2.0) / focal)


def _as_batch(value, batch: int | None, like: torch.Tensor | None = None) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=like.dtype if like is not None else None,
                        device=like.device if like is not None else None)
    if not t.is_floating_point():
        t = t.to(torch.get_default_dtype())
    t = t.reshape(-1)
    if batch is not None and t.numel() == 1 and batch != 1:
        t = t.expand(batch).clone()
    return t


@dataclass
class Intrinsics:
    """A batch of ``B`` pinhole intrinsics sharing one image size.

    Attributes:
        fx, fy: ``(B,)`` focal lengths in pixels.
        cx, cy: ``(B,)`` principal point in pixels, pixel centres at integers.
        width, height: image size in pixels (shared by the batch).
    """

    fx: torch.Tensor
    fy: torch.Tensor
    cx: torch.Tensor
    cy: torch.Tensor
    width: int
    height: int

    def __post_init__(self) -> None:
        self.width = int(self.width)
        self.height = int(self.height)
        if self.width < 1 or self.height < 1:
            raise ValueError(f"image size must be at least 1 x 1, got {self.width} x {self.height}")
        fx = _as_batch(self.fx, None)
        b = fx.shape[0]
        self.fx = fx
        self.fy = _as_batch(self.fy, b, fx)
        self.cx = _as_batch(self.cx, b, fx)
        self.cy = _as_batch(self.cy, b, fx)
        for name in ("fy", "cx", "cy"):
            if getattr(self, name).shape != (b,):
                raise ValueError(f"Intrinsics.{name} has shape {tuple(getattr(self, name).shape)}, expected ({b},)")

    # ---------------------------------------------------------------- constructors
    @classmethod
    def from_fov(
        cls,
        fov_x: float | torch.Tensor,
        width: int,
        height: int,
        fov_y: float | torch.Tensor | None = None,
        batch: int = 1,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> "Intrinsics":
        """Centred pinhole from the horizontal field of view (radians), square pixels unless ``fov_y``.

        This is Blender's ``camera_angle_x`` rule: ``fx = (W / 2) / tan(fov_x / 2)``,
        ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``.
        """
        if dtype is None:
            dtype = fov_x.dtype if isinstance(fov_x, torch.Tensor) else torch.get_default_dtype()
        fov_x_t = torch.as_tensor(fov_x, dtype=dtype, device=device).reshape(-1)
        fx = focal_from_fov(fov_x_t, width)
        fy = fx if fov_y is None else focal_from_fov(
            torch.as_tensor(fov_y, dtype=fx.dtype, device=fx.device).reshape(-1), height)
        b = max(batch, fx.numel())
        return cls(
            fx=fx.expand(b).clone(), fy=torch.as_tensor(fy).expand(b).clone(),
            cx=torch.full((b,), (width - 1) / 2.0, dtype=fx.dtype, device=fx.device),
            cy=torch.full((b,), (height - 1) / 2.0, dtype=fx.dtype, device=fx.device),
            width=width, height=height,
        )

    @classmethod
    def from_matrix(cls, K: torch.Tensor, width: int, height: int) -> "Intrinsics":
        """From ``K (B, 3, 3)`` or ``(3, 3)`` in our pixel convention (skew must be 0)."""
        K = K.reshape(-1, *K.shape[-2:])
        if K.shape[-2:] not in ((3, 3), (4, 4)):
            raise ValueError(f"expected K of shape (B, 3, 3), got {tuple(K.shape)}")
        if (K[:, 0, 1].abs() > 1e-9 * K[:, 0, 0].abs()).any():
            raise ValueError("skewed intrinsics (K[0, 1] != 0) are not supported")
        return cls(K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], width, height)

    # ---------------------------------------------------------------- properties
    def __len__(self) -> int:
        return self.fx.shape[0]

    @property
    def batch_size(self) -> int:
        return len(self)

    @property
    def dtype(self) -> torch.dtype:
        return self.fx.dtype

    @property
    def device(self) -> torch.device:
        return self.fx.device

    @property
    def K(self) -> torch.Tensor:
        """``(B, 3, 3)`` camera matrix."""
        z = torch.zeros_like(self.fx)
        o = torch.ones_like(self.fx)
        rows = [
            torch.stack([self.fx, z, self.cx], -1),
            torch.stack([z, self.fy, self.cy], -1),
            torch.stack([z, z, o], -1),
        ]
        return torch.stack(rows, -2)

    @property
    def K4(self) -> torch.Tensor:
        """``(B, 4, 4)`` homogeneous camera matrix (the form Kornia's PinholeCamera takes)."""
        out = torch.eye(4, dtype=self.dtype, device=self.device).repeat(len(self), 1, 1)
        out[:, :3, :3] = self.K
        return out

    @property
    def fov_x(self) -> torch.Tensor:
        """``(B,)`` horizontal field of view in radians (edge to edge)."""
        return fov_from_focal(self.fx, self.width)

    @property
    def fov_y(self) -> torch.Tensor:
        """``(B,)`` vertical field of view in radians (edge to edge)."""
        return fov_from_focal(self.fy, self.height)

    # ---------------------------------------------------------------- transforms
    def resize(self, width: int, height: int) -> "Intrinsics":
        """Intrinsics of the same camera rendered at ``width x height``.

        ``f -> s f`` and ``c -> s (c + 0.5) - 0.5`` per axis, ``s = new / old``.
        """
        sx = width / self.width
        sy = height / self.height
        return Intrinsics(
            self.fx * sx, self.fy * sy, sx * (self.cx + 0.5) - 0.5, sy * (self.cy + 0.5) - 0.5, width, height
        )

    def scale(self, factor: float) -> "Intrinsics":
        """Resize by ``factor`` (image size rounded to whole pixels; the exact ratio per axis is used)."""
        return self.resize(max(1, round(self.width * factor)), max(1, round(self.height * factor)))

    def crop(self, left: int, top: int, width: int, height: int) -> "Intrinsics":
        """Intrinsics of the ``width x height`` crop whose top-left pixel is ``(left, top)``."""
        return Intrinsics(self.fx, self.fy, self.cx - left, self.cy - top, width, height)

    def to(self, *args, **kwargs) -> "Intrinsics":
        return Intrinsics(self.fx.to(*args, **kwargs), self.fy.to(*args, **kwargs),
                          self.cx.to(*args, **kwargs), self.cy.to(*args, **kwargs), self.width, self.height)

    def __getitem__(self, index) -> "Intrinsics":
        sel = lambda t: t[index].reshape(-1)  # noqa: E731 - keep a batch dim for integer indices
        return Intrinsics(sel(self.fx), sel(self.fy), sel(self.cx), sel(self.cy), self.width, self.height)

    def expand(self, batch: int) -> "Intrinsics":
        """Repeat a single intrinsics ``batch`` times (no-op when already that size)."""
        if len(self) == batch:
            return self
        if len(self) != 1:
            raise ValueError(f"cannot expand a batch of {len(self)} intrinsics to {batch}")
        return Intrinsics(self.fx.expand(batch), self.fy.expand(batch), self.cx.expand(batch),
                          self.cy.expand(batch), self.width, self.height)

    # ---------------------------------------------------------------- projection
    def project(self, points_cam: torch.Tensor) -> torch.Tensor:
        """Project camera-frame points to pixels.

        Args:
            points_cam: ``(B, N, 3)`` points in OpenCV camera coordinates (z > 0 in front).

        Returns:
            ``(B, N, 2)`` pixel coordinates ``(u, v)``.
        """
        return project_points(points_cam, self.K[:, None])


@dataclass
class Cameras:
    """A batch of ``B`` pinhole cameras: intrinsics plus camera-to-world poses (OpenCV axes).

    Attributes:
        intrinsics: :class:`Intrinsics` of batch ``B`` (or 1, broadcast).
        c2w: ``(B, 4, 4)`` camera-to-world poses.
    """

    intrinsics: Intrinsics
    c2w: torch.Tensor

    def __post_init__(self) -> None:
        if self.c2w.dim() == 2:
            self.c2w = self.c2w[None]
        if self.c2w.shape[-2:] != (4, 4) or self.c2w.dim() != 3:
            raise ValueError(f"Cameras.c2w must be (B, 4, 4), got {tuple(self.c2w.shape)}")
        self.intrinsics = self.intrinsics.expand(self.c2w.shape[0])

    def __len__(self) -> int:
        return self.c2w.shape[0]

    @property
    def width(self) -> int:
        return self.intrinsics.width

    @property
    def height(self) -> int:
        return self.intrinsics.height

    @property
    def w2c(self) -> torch.Tensor:
        """``(B, 4, 4)`` world-to-camera (extrinsics)."""
        return invert_pose(self.c2w)

    @property
    def centers(self) -> torch.Tensor:
        """``(B, 3)`` camera centres in world coordinates."""
        return self.c2w[:, :3, 3]

    @property
    def optical_axes(self) -> torch.Tensor:
        """``(B, 3)`` unit viewing directions (camera +z) in world coordinates."""
        return self.c2w[:, :3, 2]

    def world_to_camera_points(self, points: torch.Tensor) -> torch.Tensor:
        """``(B, N, 3)`` world points -> ``(B, N, 3)`` camera-frame points."""
        return transform_points(self.w2c, points)

    def project(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Project world points.

        Args:
            points: ``(B, N, 3)`` world points.

        Returns:
            ``(pixels (B, N, 2), depth (B, N))`` with depth the camera z (metric z-depth).
        """
        cam = self.world_to_camera_points(points)
        return self.intrinsics.project(cam), cam[..., 2]

    def to(self, *args, **kwargs) -> "Cameras":
        return Cameras(self.intrinsics.to(*args, **kwargs), self.c2w.to(*args, **kwargs))

    def __getitem__(self, index) -> "Cameras":
        c2w = self.c2w[index]
        return Cameras(self.intrinsics[index], c2w.reshape(-1, 4, 4))

    def resize(self, width: int, height: int) -> "Cameras":
        return Cameras(self.intrinsics.resize(width, height), self.c2w)

    @staticmethod
    def cat(cameras: Sequence["Cameras"]) -> "Cameras":
        """Concatenate batches that share one image size."""
        sizes = {(c.width, c.height) for c in cameras}
        if len(sizes) != 1:
            raise ValueError(f"cannot concatenate cameras of different image sizes: {sorted(sizes)}")
        w, h = sizes.pop()
        intr = Intrinsics(torch.cat([c.intrinsics.fx for c in cameras]), torch.cat([c.intrinsics.fy for c in cameras]),
                          torch.cat([c.intrinsics.cx for c in cameras]), torch.cat([c.intrinsics.cy for c in cameras]),
                          w, h)
        return Cameras(intr, torch.cat([c.c2w for c in cameras]))

    def to_kornia(self) -> PinholeCamera:
        """The same cameras as a Kornia :class:`PinholeCamera` (intrinsics + world-to-camera)."""
        b = len(self)
        h = torch.full((b,), float(self.height), dtype=self.c2w.dtype, device=self.c2w.device)
        w = torch.full((b,), float(self.width), dtype=self.c2w.dtype, device=self.c2w.device)
        return PinholeCamera(self.intrinsics.K4, self.w2c, h, w)

    @classmethod
    def from_kornia(cls, camera: PinholeCamera) -> "Cameras":
        """From a Kornia ``PinholeCamera`` (all of the batch must share one image size)."""
        widths = camera.width.unique()
        heights = camera.height.unique()
        if widths.numel() != 1 or heights.numel() != 1:
            raise ValueError("all cameras of a batch must share one image size")
        intr = Intrinsics.from_matrix(camera.intrinsics[:, :3, :3], int(widths.item()), int(heights.item()))
        return cls(intr, invert_pose(camera.extrinsics))


def pixel_footprint(
    cameras: Cameras,
    scene_center: torch.Tensor | Sequence[float],
    scene_radius: float,
    coord_scale: float = 1.0,
) -> float:
    """World size of one pixel at the nearest object distance, in encoding coordinates.

    Per camera: nearest surface depth ``max(|centre - scene_center| - scene_radius, eps)``
    (``eps = 1e-6 max(scene_radius, 1)``: a camera inside the sphere gives a tiny footprint,
    so :func:`~anerf.models.fields.encodings.positional.auto_num_bands` saturates at
    ``max_bands``), footprint ``depth / fx``; the median over cameras (the lower middle value for
    an even count) times ``coord_scale``, the factor the field multiplies world points by before
    encoding. Square pixels are assumed (``fx``).

    Args:
        cameras: ``B`` cameras (``centers (B, 3)``, ``intrinsics.fx (B,)``).
        scene_center: ``(3,)`` centre of the bounding sphere.
        scene_radius: radius of the bounding sphere (world units, >= 0).
        coord_scale: world -> encoding coordinate factor.

    Returns:
        The footprint ``f`` (a float).
    """
    if scene_radius < 0:
        raise ValueError(f"scene_radius must be >= 0, got {scene_radius}")
    centers = cameras.centers
    center = torch.as_tensor(scene_center, dtype=centers.dtype, device=centers.device).reshape(3)
    eps = 1e-6 * max(float(scene_radius), 1.0)
    depth = ((centers - center).norm(dim=-1) - scene_radius).clamp_min(eps)  # (B,)
    footprint = depth / cameras.intrinsics.fx.to(depth)  # (B,)
    return float(footprint.median()) * float(coord_scale)
