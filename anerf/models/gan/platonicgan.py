"""Platonic GAN baseline (Henzler, Mitra, Ritschel 2019, "Escaping Plato's Cave"): z -> voxel grid -> image.

Written from the paper's description. The generator is a stack of 3D transposed convolutions::

    z (B, D) --Linear--> (C0, 4, 4, 4) --[ConvTranspose3d(4, stride 2, padding 1), PixelNorm, ReLU] x (k - 1)-->
        --ConvTranspose3d--> (4, N, N, N) = raw density + raw colour,   N = 4 * 2^k  (32 here, 64 in the paper)

with widths ``C0, C0 / 2, ...`` (at least 16). The paper's DCGAN-style stack normalises with batch
norm; batch statistics would make a sample depend on the others of its batch (renders would change
with the chunking, and 2 ranks would differ from 1), so each voxel's feature vector is normalised
on its own instead (ProGAN's pixel norm, ``x / sqrt(mean_c x^2 + 1e-8)``). The grid spans the
object box; voxel ``[d, h, w]`` sits at the box point ``lo + (hi - lo) * ((w, h, d) + 0.5) / N``
(x along ``W``, y along ``H``, z along ``D``: ``F.grid_sample``'s order). Density ``sigma = softplus(raw + density_bias)`` per box unit, colour
``sigmoid(raw)``.

Images are formed along our own pinhole camera rays (the paper rotates the grid and projects it
orthographically; here every generator of the project sees the same cameras): rays are clipped to
the box, ``S`` stratified samples read the grid trilinearly (``border`` padding: the outer half
voxel keeps its value up to the box faces), each sample standing for its bin of length
``delta = (far - near) / S`` (the midpoint rule: a uniform block integrates exactly), and one of the
paper's three image formation models makes the pixel:

* ``emission_absorption`` (the default): ``alpha_i = 1 - exp(-sigma_i delta_i)``, ``T_i`` the
  exclusive product of ``1 - alpha``; ``rgb = sum T_i alpha_i c_i + T_S bg``, opacity ``1 - T_S``,
  depth ``sum T_i alpha_i t_i`` (the shared compositor, :func:`anerf.models.rendering.compositing.composite`).
  A uniform block of density ``sigma`` crossed over a length ``L`` has opacity ``1 - exp(-sigma L)``.
* ``absorption_only``: the same opacity, no emission: a black absorber in front of the background,
  ``rgb = (1 - opacity) bg`` (the colour channels are unused).
* ``visual_hull``: occupancy ``occ(x) = 1 - exp(-sigma(x) h)`` (``h`` one voxel's edge: a voxel is
  "in" when it is opaque over its own size) and ``opacity = max_i occ(x_i)`` along the ray, again
  a black silhouette on the background; depth is the first sample with ``occ > 0.5`` (0 when none).

All three return ``opacity`` and camera z-``depth``, so silhouettes and 3D consistency are measured
for this baseline like for ANeRF. The discriminator is the shared DCGAN-like
:class:`~anerf.models.gan.discriminator.PatchDiscriminator` (``disc_norm`` of the preset). The recipe
(Adam (0.5, 0.9), lr 2.5e-3 / 1e-5, D updated only while its accuracy is at most 0.6) is the
``chairs-tiny-platonicgan`` preset; every adaptation to the CPU size is listed there and in
:class:`PlatonicConfig`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from anerf.config.checks import check_choice
from anerf.geometry import Intrinsics, PoseSampler
from anerf.geometry.random import randn
from anerf.geometry.rays import RayBundle
from anerf.models.gan.generator import PosedGenerator
from anerf.models.rendering.volume_renderer import RenderSettings
from anerf.models.rendering.compositing import composite

__all__ = ["PlatonicConfig", "VoxelSynthesis", "PlatonicGenerator", "sample_volume", "PROJECTIONS"]

PROJECTIONS = ("emission_absorption", "absorption_only", "visual_hull")


@dataclass
class PlatonicConfig:
    """The ``platonic`` section of :class:`~anerf.config.GanConfig` (``model = "platonicgan"``).

    The paper's grid is 64^3 from a 200-d code; 32^3 here is the CPU size (one voxel per pixel
    footprint at 32 px), 64 for GPUs (``chairs64-platonicgan``)."""

    grid_resolution: int = 32  # voxels per axis: 4 * 2^k (3D transposed convs from 4^3)
    base_channels: int = 128  # channels of the 4^3 start, halved per upsampling (floor 16)
    projection: str = "emission_absorption"  # or "absorption_only", "visual_hull" (the paper's three)
    density_bias: float = -1.0  # raw density offset: softplus(-1) = 0.31 per box unit at initialisation

    def validate(self, where: str) -> None:
        """Raises ``ValueError`` naming the setting (``where``: the section's name, ``GanConfig.platonic``)."""
        check_choice(f"{where}.projection", self.projection, PROJECTIONS)


def sample_volume(volume: Tensor, points: Tensor) -> Tensor:
    """Trilinear reads of a voxel grid over ``[-1, 1]^3``.

    Args:
        volume: ``(B, C, N, N, N)`` indexed ``[d, h, w]`` = ``(z, y, x)``; voxel centres at
            ``-1 + (i + 0.5) 2 / N`` (``align_corners=False``).
        points: ``(B, M, 3)`` points ``(x, y, z)`` in ``[-1, 1]^3`` (beyond the outer voxel centres the
            border value holds up to the faces).

    Returns:
        ``(B, C, M)`` interpolated values.
    """
    b, c = volume.shape[:2]
    m = points.shape[1]
    out = F.grid_sample(volume, points.reshape(b, m, 1, 1, 3).to(volume.dtype), mode="bilinear",
                        padding_mode="border", align_corners=False)  # (B, C, M, 1, 1)
    return out.reshape(b, c, m)


def pixel_norm(x: Tensor, eps: float = 1e-8) -> Tensor:
    """Each position's feature vector over the channels (dim 1) scaled to unit root-mean-square."""
    return x * torch.rsqrt(x.pow(2).mean(1, keepdim=True) + eps)


class PixelNorm(nn.Module):
    """:func:`pixel_norm` as a module."""

    def forward(self, x: Tensor) -> Tensor:
        return pixel_norm(x)


class VoxelSynthesis(nn.Module):
    """``z (B, D)`` -> ``(B, 4, N, N, N)`` raw density + colour by 3D transposed convolutions (module docstring).

    Args:
        latent_dim: size of ``z``.
        grid_resolution: ``N``, ``4 * 2^k`` with ``k >= 1``.
        base_channels: width of the ``4^3`` start (halved per upsampling, at least 16).
    """

    def __init__(self, latent_dim: int, grid_resolution: int = 32, base_channels: int = 256) -> None:
        super().__init__()
        levels = math.log2(max(1, int(grid_resolution)) / 4)
        if grid_resolution < 8 or levels != int(levels):
            raise ValueError(f"grid_resolution must be 4 * 2^k >= 8, got {grid_resolution}")
        if latent_dim < 1 or base_channels < 1:
            raise ValueError(f"latent_dim and base_channels must be positive, got {latent_dim}, {base_channels}")
        self.latent_dim, self.grid_resolution = int(latent_dim), int(grid_resolution)
        widths = [max(16, int(base_channels) // 2 ** i) for i in range(int(levels))]
        self.widths = widths
        self.fc = nn.Linear(self.latent_dim, widths[0] * 4 ** 3)
        blocks: list[nn.Module] = []
        for c_in, c_out in zip(widths[:-1], widths[1:]):
            blocks += [nn.ConvTranspose3d(c_in, c_out, 4, stride=2, padding=1), PixelNorm(), nn.ReLU()]
        self.blocks = nn.Sequential(*blocks)
        self.to_voxels = nn.ConvTranspose3d(widths[-1], 4, 4, stride=2, padding=1)

    def forward(self, z: Tensor) -> Tensor:
        """``(B, latent_dim)`` -> ``(B, 4, N, N, N)`` raw values (channel 0 density, 1-3 colour)."""
        if z.ndim != 2 or z.shape[1] != self.latent_dim:
            raise ValueError(f"VoxelSynthesis expects z of shape (B, {self.latent_dim}), got {tuple(z.shape)}")
        x = F.relu(pixel_norm(self.fc(z).reshape(z.shape[0], self.widths[0], 4, 4, 4)))
        return self.to_voxels(self.blocks(x))


class PlatonicGenerator(PosedGenerator):
    """Voxel-grid generator rendered along the cameras' rays (module docstring).

    Args:
        synthesis: :class:`VoxelSynthesis` (its ``latent_dim`` = ``shape_dim + appearance_dim``: one code).
        intrinsics, pose_sampler, aabb, background, pose_bank_size: see :class:`PosedGenerator`.
        settings: ``num_samples`` stratified samples per ray (``perturb``: jitter while training).
        shape_dim, appearance_dim: the latent split, concatenated into the one code of the paper.
        projection: one of :data:`PROJECTIONS`.
        density_bias: raw density offset.
    """

    def __init__(self, synthesis: VoxelSynthesis, intrinsics: Intrinsics, pose_sampler: PoseSampler, aabb: Tensor,
                 settings: RenderSettings, background: Tensor | None = None, shape_dim: int = 0,
                 appearance_dim: int = 0, projection: str = "emission_absorption", density_bias: float = -1.0,
                 pose_bank_size: int = 0) -> None:
        if projection not in PROJECTIONS:
            raise ValueError(f"projection must be one of {PROJECTIONS}, got {projection!r}")
        if settings.occupancy or settings.num_importance:
            raise ValueError("PlatonicGenerator renders with stratified samples only (num_importance 0, no occupancy)")
        if synthesis.latent_dim != shape_dim + appearance_dim:
            raise ValueError(f"synthesis takes {synthesis.latent_dim} dims, the code has {shape_dim + appearance_dim}")
        super().__init__(intrinsics, pose_sampler, aabb, settings, background, pose_bank_size)
        self.synthesis = synthesis
        self.shape_dim, self.appearance_dim = int(shape_dim), int(appearance_dim)
        self.projection, self.density_bias = projection, float(density_bias)

    def volume(self, z_shape: Tensor, z_app: Tensor) -> Tensor:
        """Raw ``(B, 4, N, N, N)`` grid of the codes."""
        return self.synthesis(torch.cat([z_shape, z_app], -1))

    def density_color(self, raw: Tensor) -> tuple[Tensor, Tensor]:
        """Raw grid values ``(..., 4)`` (channels last) -> ``sigma (...)`` per box unit, ``rgb (..., 3)``."""
        return F.softplus(raw[..., 0] + self.density_bias), torch.sigmoid(raw[..., 1:4])

    def render_volume(self, raw: Tensor, c2w: Tensor, grid: Tensor | None = None, *, training: bool = True,
                      generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """Render a raw grid ``(B, 4, N, N, N)`` from cameras ``c2w (B, 4, 4)`` (full images or ``grid`` patches):
        ``rgb (B, 3, h, w)`` in ``[0, 1]``, ``opacity``, camera z-``depth (B, h, w)``, ``samples_evaluated``."""
        b = c2w.shape[0]
        origins, directions, near, far, rays, size = self.box_rays(c2w, grid)
        # the generators' stratified sampler; the projections below are this model's own compositors
        t = self.renderer(training).sampler.sample(RayBundle(origins, directions, near=near, far=far), generator).t
        x = self.box_coordinates(origins[:, None, :] + t[..., None] * directions[:, None, :])  # (R, S, 3)
        r, s = t.shape
        raw_pts = sample_volume(raw, x.reshape(b, -1, 3)).permute(0, 2, 1).reshape(r, s, raw.shape[1])
        sigma, rgb = self.density_color(raw_pts.float())
        sigma = sigma * ((x.abs() <= 1.0 + 1e-4).all(-1) & (far > near)[:, None])  # nothing outside the box
        deltas = ((far - near) / s).clamp_min(0.0)[:, None].expand(r, s)  # each sample stands for its bin
        bg = self.background
        if self.projection == "visual_hull":
            h = float((self.aabb[1] - self.aabb[0]).max()) / raw.shape[-1]
            occ = -torch.expm1(-sigma * h)
            opacity = occ.amax(-1)
            hit = occ > 0.5
            first = torch.where(hit.any(-1), hit.float().argmax(-1), torch.full_like(opacity, -1).long())
            depth = torch.where(first >= 0, t.gather(-1, first.clamp_min(0)[:, None])[:, 0], torch.zeros_like(opacity))
            back = torch.ones(3, device=t.device) if bg is None else bg
            out = {"rgb": (1.0 - opacity)[:, None] * back, "opacity": opacity, "depth": depth}
        else:
            if self.projection == "absorption_only":
                rgb = torch.zeros_like(rgb)  # a black absorber: the image is the transmitted background
            out = composite(sigma, rgb, t, deltas, background=bg)
        out["samples_evaluated"] = torch.tensor(float(t.numel()), dtype=torch.float64)
        return self.images(out, rays, size)

    def render(self, z_shape: Tensor, z_app: Tensor, c2w: Tensor, grid: Tensor | None = None, *,
               raw_noise_std: float = 0.0, generator: torch.Generator | None = None, training: bool = True,
               chunk: int | None = None) -> dict[str, Tensor]:
        """Images or patches of the codes; arguments as :meth:`RadianceGenerator.render` (``raw_noise_std``:
        noise on the raw grid density, training only; ``chunk``: rays per call, whole images at a time)."""
        b = c2w.shape[0]
        h, w = (self.resolution if grid is None else grid.shape[1:3])
        per = b if chunk is None else max(1, chunk // (h * w))
        parts = []
        for s in range(0, b, per):
            e = min(b, s + per)
            raw = self.volume(z_shape[s:e], z_app[s:e])
            if raw_noise_std > 0 and training:
                noise = randn(raw[:, :1].shape, generator, raw.device) * raw_noise_std
                raw = torch.cat([raw[:, :1] + noise, raw[:, 1:]], 1)
            parts.append(self.render_volume(raw, c2w[s:e], None if grid is None else grid[s:e], training=training,
                                            generator=generator))
        out = {k: torch.cat([p[k] for p in parts]) for k in ("rgb", "opacity", "depth")}
        out["samples_evaluated"] = sum(p["samples_evaluated"] for p in parts)
        return out
