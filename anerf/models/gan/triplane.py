"""Tri-plane generator (EG3D, Chan et al. 2022; EpiGRAF): latent code -> three feature planes -> radiance.

Per image, once::

    z_shape --mapping MLP--> w --Linear--> (C0, 4, 4) --[x2 upsample, 3x3 conv, LeakyReLU] x n--> (3 F, P, P)
            = three axis-aligned planes xy, xz, yz of F channels spanning the object box

Per sample (a few hundred multiply-adds)::

    x in box -> [-1, 1]^3 -> bilinear reads of the three planes -> f = f_xy + f_xz + f_yz  (F,)
    density: f --Linear(F, H) + Softplus--> Linear(H, 1) = raw;  sigma = softplus(raw + blob(x) + bias)
    colour:  [f, A z_app] --Linear(H) + Softplus--> Linear(3) --> sigmoid = rgb

``z_app`` enters the colour decoder only, so changing it cannot move a density value (tested
bit for bit). ``A z_app`` is computed once per image and broadcast over its samples.

Solid start (StyleSDF / GRAM initialise density as a sphere SDF): ``raw += blob_weight *
sharpness * relu(radius - |x|)`` with ``|x|`` in box-normalised units and ``blob_weight`` a learned
scalar starting at 1, over a density bias of ``EMPTY_BIAS = -4``. With the defaults (radius 0.6,
sharpness 25) the untrained field is ``softplus(11) = 11`` per box unit at the centre (the ray
through the blob's centre is 99 % opaque) and ``softplus(-4) = 0.018`` outside it (a ray through the whole
box stays about 95 % transparent, and the gradient there is alive), so the first renders show
one opaque object on the background instead of fog or nothing. The blob only adds density:
outside it the decoder is as free as without it. ``solid_start=False`` gives the plain field:
``blob_weight = 0``, bias 0, ``softplus(0) = 0.69`` per unit everywhere, the usual
semi-transparent start.

Rendering reuses the generators' :class:`~anerf.models.rendering.volume_renderer.VolumeRenderer` (stratified samples in the ray's
segment inside the box): the field callable sees the rays of whole images in order, so the
plane batch lines up with the points by a reshape. Inference with ``chunk`` renders whole
images at a time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from anerf.config.checks import check_power_of_two
from anerf.geometry import Intrinsics, PoseSampler
from anerf.geometry.random import randn
from anerf.geometry.rays import RayBundle
from anerf.models.gan.generator import PosedGenerator
from anerf.models.rendering.volume_renderer import RenderSettings, conditional_field

__all__ = ["TriplaneConfig", "TriplaneSynthesis", "TriplaneDecoder", "TriplaneGenerator", "sample_triplanes",
           "plane_total_variation", "EMPTY_BIAS"]


@dataclass
class TriplaneConfig:
    """The ``triplane`` section of :class:`~anerf.config.GanConfig` (``model = "triplane"``)."""

    features: int = 16  # channels per plane
    plane_resolution: int | str = "auto"  # or a power of two; auto: the image resolution (>= 16)
    base_channels: int = 128  # channels of the 4 x 4 start of the plane CNN
    mapping_width: int = 128
    hidden: int = 32  # width of the decoders' shared layer
    solid_start: bool = True  # learned opaque blob in the middle of the box at initialisation
    blob_radius: float = 0.6  # box units
    blob_sharpness: float = 25.0  # raw density added per box unit inside the blob
    blob_fade: float | None = None  # fade the blob out over this fraction of the run (None: it stays, learned)
    bounded_planes: bool = False  # planes through tanh (no runaway feature growth, no saturated colour bands)
    plane_tv: float = 0.0  # weight of the planes' total variation in G's loss (smooth colour and density; 0: off)

    def validate(self, where: str) -> None:
        """Raises ``ValueError`` naming the setting (``where``: the section's name, ``GanConfig.triplane``)."""
        if self.plane_resolution != "auto":
            check_power_of_two(f"{where}.plane_resolution", self.plane_resolution, 8)

#: raw density outside the initial blob: softplus(-4) = 0.018 per box unit, a ray through the whole
#: box (length 2 to 3.5) stays 96-94 % transparent, and the gradient sigmoid(-4) = 0.018 is alive
EMPTY_BIAS = -4.0


def sample_triplanes(planes: Tensor, points: Tensor) -> Tensor:
    """Bilinear reads of three axis-aligned planes, summed.

    Args:
        planes: ``(B, 3, F, P, P)`` feature planes xy, xz, yz over ``[-1, 1]^2`` (``align_corners=False``:
            the plane's pixel centres tile the box).
        points: ``(B, M, 3)`` points in ``[-1, 1]^3`` (outside: zero padding, i.e. no features).

    Returns:
        ``(B, F, M)`` summed features (channels first: the decoders multiply from the left, no transpose).
    """
    b, _, f, p, _ = planes.shape
    m = points.shape[1]
    # plane k is indexed by two coordinates: xy -> (x, y), xz -> (x, z), yz -> (y, z)
    coords = torch.stack([points[..., [0, 1]], points[..., [0, 2]], points[..., [1, 2]]], 1)  # (B, 3, M, 2)
    feats = F.grid_sample(planes.reshape(b * 3, f, p, p), coords.reshape(b * 3, m, 1, 2), mode="bilinear",
                          padding_mode="zeros", align_corners=False)  # (B*3, F, M, 1)
    return feats.reshape(b, 3, f, m).sum(1)


def plane_total_variation(planes: Tensor) -> Tensor:
    """Mean squared difference of neighbouring texels of ``(B, 3, F, P, P)`` planes (both axes), a scalar.

    The smoothness term of K-Planes / TensoRF: the D only ever sees the first surface a ray meets,
    so features inside and around an object are unconstrained and, from a random start, vary texel
    to texel; with jittered samples that variation shows as colour bands across every surface."""
    dx = planes[..., :, 1:] - planes[..., :, :-1]
    dy = planes[..., 1:, :] - planes[..., :-1, :]
    return dx.pow(2).mean() + dy.pow(2).mean()


class TriplaneSynthesis(nn.Module):
    """``z_shape (B, D)`` -> planes ``(B, 3, F, P, P)``: a mapping MLP and a small upsampling CNN.

    Args:
        shape_dim: latent size ``D``.
        features: channels per plane ``F``.
        plane_resolution: ``P``, a power of two >= 8.
        base_channels: channels of the 4 x 4 start (halved at each upsampling, at least ``2 F``).
        mapping_width: width of the 2-layer mapping MLP.
        bounded: planes through ``tanh`` (each feature in ``(-1, 1)``). Unbounded, the adversarial
            gradient grew the features of the demo's run to std 50 within 800 steps (seven layers
            compound every step), the decoders' sigmoids saturated and colour flipped between
            extremes from texel to texel: the rainbow bands across every surface. Bounded, only
            the two decoder layers can sharpen the field.
    """

    def __init__(self, shape_dim: int, features: int = 16, plane_resolution: int = 32, base_channels: int = 128,
                 mapping_width: int = 128, bounded: bool = False) -> None:
        super().__init__()
        if plane_resolution < 8 or plane_resolution & (plane_resolution - 1):
            raise ValueError(f"plane_resolution must be a power of two >= 8, got {plane_resolution}")
        if shape_dim < 1:
            raise ValueError(f"the tri-plane generator needs a shape code (shape_dim >= 1), got {shape_dim}")
        self.features, self.plane_resolution, self.bounded = features, plane_resolution, bounded
        self.mapping = nn.Sequential(nn.Linear(shape_dim, mapping_width), nn.LeakyReLU(0.2),
                                     nn.Linear(mapping_width, mapping_width), nn.LeakyReLU(0.2))
        self.base_channels = base_channels
        self.start = nn.Linear(mapping_width, base_channels * 16)
        blocks: list[nn.Module] = []
        c, size = base_channels, 4
        while size < plane_resolution:
            c_out = max(c // 2, 2 * features)
            blocks += [nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
                       nn.Conv2d(c, c_out, 3, padding=1), nn.LeakyReLU(0.2)]
            c, size = c_out, size * 2
        self.blocks = nn.Sequential(*blocks)
        self.out = nn.Conv2d(c, 3 * features, 3, padding=1)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """He initialisation for LeakyReLU(0.2) (zero biases), and an output layer scaled so the three
        planes' summed features have about unit variance per channel.

        PyTorch's default init shrinks activations by about sqrt(3) per layer: through these seven
        layers the planes started at std 0.04 and varied with the code by 0.001, so every code gave
        the same object and the first thousand steps went into growing the features (to std 47).
        With this init different codes give different planes from the first step."""
        for m in self.modules():
            if isinstance(m, (nn.Linear, nn.Conv2d)):
                nn.init.kaiming_normal_(m.weight, a=0.2, nonlinearity="leaky_relu")
                nn.init.zeros_(m.bias)
        # linear output: Var(out) = fan_in Var(w) E[h^2]; He-init layers keep E[h^2] near 1, so
        # std 1 / sqrt(3 fan_in) gives each plane variance 1/3 and their sum variance 1
        fan_in = self.out.in_channels * 9
        nn.init.normal_(self.out.weight, std=1.0 / math.sqrt(3.0 * fan_in))

    def forward(self, z_shape: Tensor) -> Tensor:
        b = z_shape.shape[0]
        w = self.mapping(z_shape)
        x = F.leaky_relu(self.start(w), 0.2).reshape(b, self.base_channels, 4, 4)
        x = self.out(self.blocks(x))
        if self.bounded:
            x = torch.tanh(x)
        p = self.plane_resolution
        return x.reshape(b, 3, self.features, p, p)


class TriplaneDecoder(nn.Module):
    """Summed plane features -> ``(sigma, rgb)``; ``z_app`` only in the colour branch (module docstring).

    One shared pre-activation ``a = W f + b`` (``hidden`` wide) feeds both branches::

        sigma = softplus(w_s . relu(a) + blob(x) + density_bias)
        rgb   = sigmoid(W_c relu(a + A z_app) + b_c)

    (ReLU inside: on the CPU softplus over every sample's hidden layer cost a fifth of a step.)

    so a point costs about ``F * hidden + 4 * hidden`` multiply-adds (700 with the defaults), and
    ``A z_app`` (once per image) moves colours only.

    Args:
        features: ``F``.
        appearance_dim: size of ``z_app`` (0: colour from the planes alone).
        hidden: width of the shared layer.
        solid_start: the learned blob term (module docstring); ``False``: ``blob_weight`` is 0.
        blob_radius, blob_sharpness: the blob's radius (box units) and slope per unit.
        density_bias: constant added to the raw density.
    """

    def __init__(self, features: int, appearance_dim: int, hidden: int = 32, solid_start: bool = True,
                 blob_radius: float = 0.6, blob_sharpness: float = 25.0, density_bias: float | None = None) -> None:
        super().__init__()
        self.hidden = nn.Linear(features, hidden)
        self.density_out = nn.Linear(hidden, 1)
        self.app = nn.Linear(appearance_dim, hidden, bias=False) if appearance_dim > 0 else None
        self.color_out = nn.Linear(hidden, 3)
        self.blob_weight = nn.Parameter(torch.tensor(1.0 if solid_start else 0.0))
        self.blob_scale = 1.0  # schedule factor (TriplaneGenerator.set_progress), not state
        self.blob_radius, self.blob_sharpness = blob_radius, blob_sharpness
        self.density_bias = (EMPTY_BIAS if solid_start else 0.0) if density_bias is None else density_bias
        self.appearance_dim = appearance_dim

    def blob(self, x: Tensor) -> Tensor:
        """``(..., 3)`` box-normalised points -> ``(...)`` the blob's raw density."""
        if self.blob_scale <= 0:
            return torch.zeros_like(x[..., 0])
        return self.blob_scale * self.blob_weight * self.blob_sharpness * torch.relu(self.blob_radius - x.norm(dim=-1))

    def forward(self, feats: Tensor, x: Tensor, z_app: Tensor | None, raw_noise_std: float = 0.0,
                generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """``feats (B, F, M)``, ``x (B, M, 3)`` normalised points, ``z_app (B, A)`` -> sigma ``(B, M)``, rgb ``(B, M, 3)``.

        ``raw_noise_std``: Gaussian noise on the raw density (GRAF's density noise, training only)."""
        a = torch.baddbmm(self.hidden.bias[None, :, None], self.hidden.weight.expand(feats.shape[0], -1, -1), feats)
        raw = torch.matmul(self.density_out.weight, torch.relu(a))[:, 0] + self.density_out.bias
        raw = raw + self.blob(x) + self.density_bias
        if raw_noise_std > 0:
            raw = raw + raw_noise_std * randn(raw.shape, generator, raw.device)
        sigma = F.softplus(raw)
        if self.app is not None and z_app is not None:
            a = a + self.app(z_app)[:, :, None]  # once per image, broadcast over its samples
        rgb = torch.sigmoid(torch.matmul(self.color_out.weight, torch.relu(a)) + self.color_out.bias[:, None])
        return sigma, rgb.transpose(1, 2)


class TriplaneGenerator(PosedGenerator):
    """Latent code + camera -> image through tri-planes; the interface of :class:`~anerf.models.gan.generator.RadianceGenerator`.

    Args:
        synthesis: :class:`TriplaneSynthesis` (shape code -> planes).
        decoder: :class:`TriplaneDecoder`.
        intrinsics: pinhole intrinsics of the full image (batch 1).
        pose_sampler: the pose prior (orbits, consistency; training poses too unless a pose bank is set).
        aabb: ``(2, 3)`` object box; the planes span it.
        settings: stratified samples per ray (occupancy marching is per scene, not per latent: refused).
        background: ``(3,)`` colour behind the object, or ``None``.
        pose_bank_size: room for the collection's real poses (:meth:`set_pose_bank`); 0: none.
        blob_fade: fade the initial blob out over this fraction of the run (:meth:`set_progress`); None: keep it.
        plane_tv: weight of :func:`plane_total_variation`; training renders report ``weight * TV`` of
            their planes as ``regularizer`` (the trainer adds it to G's loss); 0: none.
    """

    def __init__(self, synthesis: TriplaneSynthesis, decoder: TriplaneDecoder, intrinsics: Intrinsics,
                 pose_sampler: PoseSampler, aabb: Tensor, settings: RenderSettings,
                 background: Tensor | None = None, shape_dim: int = 0, appearance_dim: int = 0,
                 latent: bool = True, pose_bank_size: int = 0, blob_fade: float | None = None,
                 plane_tv: float = 0.0) -> None:
        if settings.occupancy or settings.num_importance:
            raise ValueError("TriplaneGenerator renders with stratified samples only (num_importance 0, no occupancy)")
        super().__init__(intrinsics, pose_sampler, aabb, settings, background, pose_bank_size)
        self.synthesis, self.decoder = synthesis, decoder
        self.shape_dim, self.appearance_dim, self.latent = shape_dim, appearance_dim, latent
        self.blob_fade = blob_fade
        self.plane_tv = float(plane_tv)

    def set_progress(self, progress: float) -> None:
        """The run's fraction of planned images: with ``blob_fade`` the initial blob fades out linearly
        over that fraction (the planes then carry all the density)."""
        if self.blob_fade:
            self.decoder.blob_scale = max(0.0, 1.0 - progress / self.blob_fade)

    def _field(self, planes: Tensor, z_app: Tensor | None, raw_noise_std: float, generator):
        def field(points: Tensor, dirs: Tensor, z_shape=None, z_app_ray=None, **_):  # noqa: ARG001
            b = planes.shape[0]
            lead = points.shape[:-1]  # (R, S) with R = b * rays_per_image, image-major
            x = self.box_coordinates(points).reshape(b, -1, 3)
            sigma, rgb = self.decoder(sample_triplanes(planes, x), x, z_app, raw_noise_std, generator)
            # samples outside the box (numerically at its faces) hold nothing
            inside = (x.abs() <= 1.0 + 1e-4).all(-1)
            sigma = sigma * inside
            return sigma.reshape(lead), rgb.reshape(*lead, 3)

        return field

    def _render_images(self, z_shape, z_app, origins, directions, near, far, training, generator, noise):
        planes = self.synthesis(z_shape)
        field = self._field(planes, z_app if self.appearance_dim else None, noise if training else 0.0, generator)
        out = self.renderer(training).render(RayBundle(origins, directions, near=near, far=far), conditional_field(field),
                                             background=self.background, generator=generator, training=training)
        if training and self.plane_tv > 0:
            out["regularizer"] = self.plane_tv * plane_total_variation(planes) * planes.shape[0]  # summed over images
        return out

    def render(self, z_shape: Tensor, z_app: Tensor, c2w: Tensor, grid: Tensor | None = None, *,
               raw_noise_std: float = 0.0, generator: torch.Generator | None = None, training: bool = True,
               chunk: int | None = None) -> dict[str, Tensor]:
        """Images or patches: ``rgb (B, 3, h, w)`` in ``[0, 1]``, ``depth (B, h, w)`` camera z (0: nothing hit),
        ``opacity (B, h, w)``, ``samples_evaluated``; arguments as :meth:`RadianceGenerator.render`
        (``raw_noise_std``: density noise, training only)."""
        b = c2w.shape[0]
        origins, directions, near, far, rays, size = self.box_rays(c2w, grid)
        n = rays.origins.shape[1]
        per = b if chunk is None else max(1, chunk // n)  # whole images per chunk
        parts = []
        for s in range(0, b, per):
            e = min(b, s + per)
            rs = slice(s * n, e * n)
            parts.append(self._render_images(z_shape[s:e], z_app[s:e], origins[rs], directions[rs], near[rs],
                                             far[rs], training, generator, raw_noise_std))
        out = {k: torch.cat([p[k] for p in parts]) for k in ("rgb", "opacity", "depth")}
        out["samples_evaluated"] = sum(p["samples_evaluated"] for p in parts)
        images = self.images(out, rays, size)
        if "regularizer" in parts[0]:  # the per-image mean over the whole batch
            images["regularizer"] = sum(p["regularizer"] for p in parts) / b
        return images

    def density(self, z_shape: Tensor, points: Tensor) -> Tensor:
        """``sigma (B, M)`` of ``points (B, M, 3)`` (world) for shape codes ``z_shape (B, D)`` (tests, meshing)."""
        x = self.box_coordinates(points)
        planes = self.synthesis(z_shape)
        za = torch.zeros(points.shape[0], self.appearance_dim, device=points.device) if self.appearance_dim else None
        return self.decoder(sample_triplanes(planes, x), x, za)[0]


def plane_resolution_for(image_resolution: int) -> int:
    """Planes at the image resolution (one plane texel per pixel footprint at the object), at least 16."""
    return max(16, 2 ** math.ceil(math.log2(image_resolution)))
