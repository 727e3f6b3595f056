"""HoloGAN baseline (Nguyen-Phuoc et al. 2019): a learned 3D feature volume, rotated by the camera, projected.

Written from the paper's description::

    learned constant (C0, 4, 4, 4) --AdaIN(z)--> [ConvTranspose3d(4, stride 2, padding 1), AdaIN(z), LeakyReLU] x k
        -> volume V (Cv, N, N, N),  N = 4 * 2^k  (16 here and in the paper)
    rigid rotation of V by the camera's azimuth / elevation (trilinear resampling, module below)
        -> [Conv3d(3, padding 1), LeakyReLU] x 2                                       (Cv, N, N, N), camera-aligned
    projection unit: depth folded into channels (Cv N, N, N) --Conv2d 1x1, LeakyReLU--> (P, N, N)
        -> [ConvTranspose2d(4, stride 2, padding 1), AdaIN(z), LeakyReLU] x m -> Conv2d(3 x 3) -> tanh   (3, R, R)

``AdaIN(z)``: instance normalisation, then ``(1 + gamma(z)) x + beta(z)`` with ``gamma, beta`` a linear map
of the code per layer (the paper's style-based control). The code is one vector: ``z_shape`` and
``z_app`` of the loop are concatenated (HoloGAN does not split shape and appearance).

**The rotation.** The canonical volume is indexed ``[d, h, w]`` = world ``(z, y, x)`` over ``[-1, 1]^3``
(``F.grid_sample``'s order). For a camera at azimuth ``az``, elevation ``el`` (radians, z up, as
:func:`anerf.geometry.pose_angles`), ``R = look_at(spherical_to_cartesian(az, el), 0, up z)[:3, :3]`` holds
the camera's axes (OpenCV: x right, y down, z forward) in world coordinates. The rotated volume is
camera-aligned: its voxel ``[d, h, w]`` at camera-frame point ``p_c = (x, y, z)`` (x along ``w``,
y along ``h``, depth z along ``d``) reads the canonical volume at ``R p_c``::

    V_cam[d, h, w] = V_world(R p_c)      (F.affine_grid with theta = [R | 0], align_corners=False)

so a feature at world point ``p_w`` appears at ``p_c = R^T p_w``. At ``az = el = 0`` (camera on +x)
camera x = world y, camera y = -world z, camera z = -world x; a 90-degree azimuth maps voxel
centres onto voxel centres, so the resampling there is an exact permutation of the axes (tested).
Only the angles are used: HoloGAN has no camera distance or intrinsics, and its images have no depth
or opacity (``render`` returns ``None`` for both; silhouettes and 3D consistency are reported as null).

The discriminator is the shared :class:`~anerf.models.gan.discriminator.PatchDiscriminator` with spectral
and instance norm; the recipe (Adam 1e-4, (0.5, 0.999), two G steps per D step, poses from the
collection's prior) is the ``chairs-tiny-hologan`` preset. Left out: the style discriminator and the
latent-reconstruction (identity) loss of the paper. Sizes: :class:`HologanConfig`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from anerf.geometry import Intrinsics, PoseSampler, look_at, pose_angles, sample_image_patches, spherical_to_cartesian
from anerf.models.gan.generator import PosedGenerator
from anerf.models.rendering.volume_renderer import RenderSettings

__all__ = ["HologanConfig", "AdaIN", "HoloSynthesis", "HoloGenerator", "rotation_from_angles", "rotate_volume"]


@dataclass
class HologanConfig:
    """The ``hologan`` section of :class:`~anerf.config.GanConfig` (``model = "hologan"``).

    The paper (64 px): a 4^3 x 512 constant, 3D deconvs to 16^3 x 64, two 3D convs after the
    rotation, projection to 16^2 x 1024, 2D deconvs to 64 px. CPU size at 32 px: 4^3 x 128 ->
    16^3 x 32, projection to 16^2 x 256, one 2D deconv to 32 px."""

    base_channels: int = 128  # channels of the learned 4^3 constant
    volume_resolution: int = 16  # side of the rotated feature volume (4 * 2^k)
    volume_channels: int = 32  # channels of the rotated volume
    projection_channels: int = 256  # channels after the projection unit's 1 x 1 conv
    image_channels: int = 64  # channels at the output resolution (doubled per coarser 2D level, capped)

_SLOPE = 0.2


def rotation_from_angles(azimuth: Tensor, elevation: Tensor) -> Tensor:
    """``(B, 3, 3)`` camera axes in world coordinates of a camera at ``(azimuth, elevation)`` looking at the
    origin, z up (OpenCV columns: right, down, forward)."""
    eye = spherical_to_cartesian(azimuth, elevation, 1.0)
    return look_at(eye, torch.zeros(3, dtype=eye.dtype, device=eye.device),
                   up=torch.tensor([0.0, 0.0, 1.0], dtype=eye.dtype, device=eye.device))[..., :3, :3]


def rotate_volume(volume: Tensor, rotation: Tensor) -> Tensor:
    """Resample ``(B, C, N, N, N)`` so that voxel ``p_c`` of the result reads ``rotation @ p_c`` (module docstring).

    Args:
        volume: canonical volume, ``[d, h, w]`` = ``(z, y, x)`` over ``[-1, 1]^3``.
        rotation: ``(B, 3, 3)`` (camera axes as columns, :func:`rotation_from_angles`).

    Returns:
        ``(B, C, N, N, N)`` camera-aligned volume (trilinear, zeros outside the canonical cube).
    """
    b = volume.shape[0]
    theta = torch.cat([rotation.to(volume.dtype), torch.zeros(b, 3, 1, dtype=volume.dtype, device=volume.device)], -1)
    grid = F.affine_grid(theta, list(volume.shape), align_corners=False)
    return F.grid_sample(volume, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


class AdaIN(nn.Module):
    """Instance norm of ``x (B, C, ...)``, then ``(1 + gamma(z)) x + beta(z)``; ``gamma, beta`` linear in ``z``."""

    def __init__(self, channels: int, latent_dim: int) -> None:
        super().__init__()
        self.affine = nn.Linear(latent_dim, 2 * channels)

    def forward(self, x: Tensor, z: Tensor) -> Tensor:
        dims = tuple(range(2, x.ndim))
        mu = x.mean(dims, keepdim=True)
        var = x.var(dims, unbiased=False, keepdim=True)
        gamma, beta = self.affine(z).chunk(2, -1)
        shape = (x.shape[0], x.shape[1]) + (1,) * len(dims)
        return (x - mu) * torch.rsqrt(var + 1e-5) * (1.0 + gamma.reshape(shape)) + beta.reshape(shape)


def _levels(name: str, value: int, base: int) -> int:
    """``k`` with ``value = base * 2^k``, ``k >= 1`` (``ValueError`` naming ``name`` otherwise)."""
    lv = math.log2(max(1, int(value)) / base)
    if lv < 1 or lv != int(lv):
        raise ValueError(f"{name} must be {base} * 2^k with k >= 1, got {value}")
    return int(lv)


class HoloSynthesis(nn.Module):
    """``z`` and camera rotations -> images ``(B, 3, R, R)`` in ``[-1, 1]`` (module docstring).

    Args:
        latent_dim: size of ``z``.
        resolution: output side ``R`` (``volume_resolution * 2^m``, ``m >= 1``).
        base_channels: channels of the learned ``4^3`` constant.
        volume_resolution: side ``N`` of the rotated volume (``4 * 2^k``).
        volume_channels: channels ``Cv`` of the rotated volume.
        projection_channels: ``P``, channels after the projection unit.
        image_channels: channels at the output resolution (doubled per coarser 2D level, capped at ``P``).
    """

    def __init__(self, latent_dim: int, resolution: int = 32, base_channels: int = 128, volume_resolution: int = 16,
                 volume_channels: int = 32, projection_channels: int = 256, image_channels: int = 64) -> None:
        super().__init__()
        if latent_dim < 1:
            raise ValueError(f"latent_dim must be positive, got {latent_dim}")
        k = _levels("volume_resolution", volume_resolution, 4)
        m = _levels("resolution", resolution, volume_resolution)  # 2D upsamplings
        self.latent_dim, self.resolution = int(latent_dim), int(resolution)
        self.volume_resolution = int(volume_resolution)
        w3 = [max(volume_channels, base_channels // 2 ** i) for i in range(k)] + [volume_channels]
        self.const = nn.Parameter(torch.randn(1, w3[0], 4, 4, 4))
        self.const_style = AdaIN(w3[0], latent_dim)
        # no biases before AdaIN: its instance norm removes them (their gradient is rounding noise, which Adam
        # would turn into full-size steps)
        self.up3 = nn.ModuleList(nn.ConvTranspose3d(a, b, 4, stride=2, padding=1, bias=False)
                                 for a, b in zip(w3[:-1], w3[1:]))
        self.style3 = nn.ModuleList(AdaIN(c, latent_dim) for c in w3[1:])
        self.post = nn.ModuleList(nn.Conv3d(volume_channels, volume_channels, 3, padding=1) for _ in range(2))
        self.project = nn.Conv2d(volume_channels * volume_resolution, projection_channels, 1)
        w2 = [projection_channels] + [min(projection_channels, image_channels * 2 ** (m - 1 - i)) for i in range(m)]
        self.up2 = nn.ModuleList(nn.ConvTranspose2d(a, b, 4, stride=2, padding=1, bias=False)
                                 for a, b in zip(w2[:-1], w2[1:]))
        self.style2 = nn.ModuleList(AdaIN(c, latent_dim) for c in w2[1:])
        self.to_rgb = nn.Conv2d(w2[-1], 3, 3, padding=1)
        self.channels_3d, self.channels_2d = w3, w2

    def canonical(self, z: Tensor) -> Tensor:
        """The unrotated feature volume ``(B, Cv, N, N, N)`` of codes ``z (B, latent_dim)``."""
        if z.ndim != 2 or z.shape[1] != self.latent_dim:
            raise ValueError(f"HoloSynthesis expects z of shape (B, {self.latent_dim}), got {tuple(z.shape)}")
        x = F.leaky_relu(self.const_style(self.const.expand(z.shape[0], -1, -1, -1, -1), z), _SLOPE)
        for up, style in zip(self.up3, self.style3):
            x = F.leaky_relu(style(up(x), z), _SLOPE)
        return x

    def forward(self, z: Tensor, rotation: Tensor) -> Tensor:
        """Images ``(B, 3, R, R)`` in ``[-1, 1]`` of codes ``z`` seen with camera rotations ``(B, 3, 3)``."""
        x = rotate_volume(self.canonical(z), rotation)
        for conv in self.post:
            x = F.leaky_relu(conv(x), _SLOPE)
        b, c, d, h, w = x.shape
        x = F.leaky_relu(self.project(x.reshape(b, c * d, h, w)), _SLOPE)  # depth folded into channels
        for up, style in zip(self.up2, self.style2):
            x = F.leaky_relu(style(up(x), z), _SLOPE)
        return torch.tanh(self.to_rgb(x))


class HoloGenerator(PosedGenerator):
    """HoloGAN behind the generator interface: poses reduced to azimuth / elevation, no depth, no opacity.

    Args:
        synthesis: :class:`HoloSynthesis` (``latent_dim = shape_dim + appearance_dim``).
        intrinsics, pose_sampler, aabb, pose_bank_size: see :class:`PosedGenerator` (the intrinsics only size
            the image; the pose sampler's target is the centre of rotation).
        shape_dim, appearance_dim: the latent split, concatenated into HoloGAN's one code.
    """

    renders_any_resolution = False  # 2D deconvs after the projection unit: a fixed image size

    def __init__(self, synthesis: HoloSynthesis, intrinsics: Intrinsics, pose_sampler: PoseSampler, aabb: Tensor,
                 shape_dim: int = 0, appearance_dim: int = 0, pose_bank_size: int = 0) -> None:
        if synthesis.latent_dim != shape_dim + appearance_dim:
            raise ValueError(f"synthesis takes {synthesis.latent_dim} dims, the code has {shape_dim + appearance_dim}")
        if (intrinsics.height, intrinsics.width) != (synthesis.resolution, synthesis.resolution):
            raise ValueError(f"images are {synthesis.resolution} px, the intrinsics {intrinsics.height} x "
                             f"{intrinsics.width}")
        super().__init__(intrinsics, pose_sampler, aabb, RenderSettings(num_samples=1), None, pose_bank_size)
        self.synthesis = synthesis
        self.shape_dim, self.appearance_dim = int(shape_dim), int(appearance_dim)

    def rotations(self, c2w: Tensor) -> Tensor:
        """``(B, 3, 3)`` rotations of poses ``(B, 4, 4)``: their azimuth / elevation about the prior's target."""
        az, el, _ = pose_angles(c2w.float(), target=tuple(self.pose_sampler.target))
        return rotation_from_angles(az, el)

    def render(self, z_shape: Tensor, z_app: Tensor, c2w: Tensor, grid: Tensor | None = None, *,
               raw_noise_std: float = 0.0, generator: torch.Generator | None = None, training: bool = True,
               chunk: int | None = None) -> dict[str, Tensor]:
        """``rgb (B, 3, h, w)`` in ``[0, 1]`` (``grid``: patches resampled from the full image); ``depth`` and
        ``opacity`` are ``None``: the projection unit forms pixels, no ray has a depth or an opacity."""
        b = c2w.shape[0]
        per = b if chunk is None else max(1, chunk // (self.synthesis.resolution ** 2))
        z = torch.cat([z_shape, z_app], -1)
        rot = self.rotations(c2w)
        img = torch.cat([self.synthesis(z[s:s + per], rot[s:s + per]) for s in range(0, b, per)])
        if grid is not None:
            img = sample_image_patches(img, grid)
        return {"rgb": (img + 1.0) * 0.5, "depth": None, "opacity": None,
                "samples_evaluated": torch.zeros((), dtype=torch.float64)}
