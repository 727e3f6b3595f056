"""The ANeRF generator ``G = R o F``: latent code + camera -> image (GRAF, Schwarz et al. 2020).

``F`` is a latent-conditioned :class:`~anerf.models.fields.mlp_field.RadianceField`: the shape code
``z_shape`` enters the density trunk, the appearance code ``z_app`` only the colour head, so a
new ``z_app`` repaints an object without moving a single density value. ``R`` is the volume
renderer of :mod:`anerf.models.rendering.volume_renderer`, run on rays of pinhole cameras whose poses come from
the dataset's pose prior (an :class:`anerf.geometry.PoseSampler`).

Images are rendered either whole (every pixel centre) or as GRAF's sparse ``K x K`` patches: a
grid of rays spread over a random fraction ``s`` of the image with a random shift
(:func:`anerf.geometry.sample_patch_grid`); the discriminator sees real patches sampled with the
same kind of grid, so it compares like with like at every scale.

Only the scene box is sampled: rays are clipped to the object box (near / far from
:func:`anerf.geometry.intersect_aabb`), rays that miss it see the background alone.
"""

from __future__ import annotations

import copy
import functools

import torch
from torch import Tensor, nn

from anerf.geometry import Intrinsics, PoseSampler, intersect_aabb, patch_grid_to_pixels, rays_from_intrinsics
from anerf.geometry.random import randint, randn
from anerf.geometry.rays import RayBundle
from anerf.models.rendering.volume_renderer import RenderSettings, VolumeRenderer, conditional_field
from anerf.models.rendering.samplers import PDFSampler, StratifiedSampler

__all__ = ["PosedGenerator", "RadianceGenerator", "ema_update", "copy_for_ema"]


class PosedGenerator(nn.Module):
    """What every generator that renders from cameras shares: intrinsics, the pose prior and an optional
    bank of real poses, the object box, the background, and rays clipped to the box.

    Subclasses set ``shape_dim`` / ``appearance_dim`` (and ``latent = False`` for one shared object)
    and implement :meth:`render` (with :meth:`box_rays`, :meth:`box_coordinates` and :meth:`images`);
    :meth:`forward` maps rendered colour to the discriminator's ``[-1, 1]``.

    Args:
        intrinsics: pinhole intrinsics of the full output image (batch 1).
        pose_sampler: the pose prior (camera-to-world poses, OpenCV axes).
        aabb: ``(2, 3)`` box the object lives in (rays are clipped to it).
        settings: sampling along the rays.
        background: ``(3,)`` colour behind the object, or ``None`` (black, no compositing).
        pose_bank_size: room for the collection's real poses (:meth:`set_pose_bank`); 0: poses from the prior.
    """

    shape_dim: int = 0
    appearance_dim: int = 0
    latent: bool = True  # False: every code is zero (the --no-latent ablation: one object)

    def __init__(self, intrinsics: Intrinsics, pose_sampler: PoseSampler, aabb: Tensor, settings: RenderSettings,
                 background: Tensor | None = None, pose_bank_size: int = 0) -> None:
        super().__init__()
        self.intrinsics = intrinsics
        self.pose_sampler = pose_sampler
        self.settings = settings
        self.register_buffer("aabb", torch.as_tensor(aabb, dtype=torch.float32).reshape(2, 3).clone())
        self.register_buffer("background", None if background is None
                             else torch.as_tensor(background, dtype=torch.float32).reshape(3).clone())
        self.register_buffer("pose_bank", torch.zeros(pose_bank_size, 4, 4))

    def renderer(self, training: bool = True) -> VolumeRenderer:
        """The volume renderer of this generator: ``settings.num_samples`` stratified samples per ray
        (jittered while training when ``settings.perturb``), plus a hierarchical pass of
        ``settings.num_importance`` samples when set."""
        s = self.settings
        perturb = s.perturb and training
        bounds = dict(unbounded=s.unbounded, last_delta=s.last_delta)
        importance = PDFSampler(s.num_importance, perturb, **bounds) if s.num_importance > 0 else None
        return VolumeRenderer(StratifiedSampler(s.num_samples, perturb, **bounds), importance,
                              early_stop_eps=s.early_stop_eps, segment=s.segment)

    @property
    def resolution(self) -> tuple[int, int]:
        """``(height, width)`` of full images."""
        return self.intrinsics.height, self.intrinsics.width

    #: whether :meth:`set_output_resolution` may change the image size (rays from intrinsics: any size)
    renders_any_resolution: bool = True

    def set_output_resolution(self, height: int, width: int | None = None) -> None:
        """Render full images of ``height x width`` (default square) from here on: the same cameras' intrinsics
        resized (:meth:`anerf.geometry.Intrinsics.resize`), so a generator trained at 32 px renders the same
        scenes at 64 px with a ray through every new pixel centre (patch grids, normalised to the first and last
        pixel centres, follow the new pixels).

        Raises:
            ValueError: for a generator whose image size is fixed by its architecture, or a size below 1.
        """
        width = height if width is None else width
        if (int(height), int(width)) == self.resolution:
            return
        if not self.renders_any_resolution:
            raise ValueError(f"{type(self).__name__} renders {self.intrinsics.height} x {self.intrinsics.width} px "
                             "only (its image size is fixed by its layers)")
        if int(height) < 1 or int(width) < 1:
            raise ValueError(f"the output resolution must be positive, got {height} x {width}")
        self.intrinsics = self.intrinsics.resize(int(width), int(height))

    def sample_latents(self, n: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """``z_shape (n, shape_dim)``, ``z_app (n, appearance_dim)`` ~ N(0, I) (zeros without a latent)."""
        z = randn((n, self.shape_dim + self.appearance_dim), generator, self.aabb.device)
        if not self.latent:
            z = torch.zeros_like(z)
        return z[:, :self.shape_dim], z[:, self.shape_dim:]

    def box_coordinates(self, points: Tensor) -> Tensor:
        """World points ``(..., 3)`` -> the box's normalised coordinates ``[-1, 1]^3`` (outside: beyond)."""
        lo, hi = self.aabb[0], self.aabb[1]
        return 2.0 * (points - lo) / (hi - lo) - 1.0

    def set_pose_bank(self, poses: Tensor) -> None:
        """Draw training poses uniformly from these ``(N, 4, 4)`` real camera-to-world poses (the data decides)."""
        self.pose_bank = poses.detach().to(self.aabb).reshape(-1, 4, 4).clone()

    def sample_poses(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        """``(n, 4, 4)`` camera-to-world poses: uniform over the pose bank when set, else from the pose prior."""
        if self.pose_bank.shape[0]:
            return self.pose_bank[randint(0, self.pose_bank.shape[0], (n,), generator, self.aabb.device)]
        return self.pose_sampler.sample(n, generator=generator, dtype=torch.float32).to(self.aabb.device)

    def box_rays(self, c2w: Tensor, grid: Tensor | None = None):
        """Rays of full images or patches, clipped to the box.

        Args:
            c2w: ``(B, 4, 4)`` camera-to-world poses.
            grid: ``(B, K, K, 2)`` normalised patch coordinates (:func:`anerf.geometry.sample_patch_grid`),
                or ``None`` for every pixel of the full image.

        Returns:
            ``origins, directions (B * N, 3)``, ``near, far (B * N,)`` (image-major), the rays (for
            ``z_scale``) and the output size ``(h, w)``.
        """
        b = c2w.shape[0]
        h, w = self.resolution
        pixels = None
        if grid is not None:
            if grid.dim() != 4 or grid.shape[0] != b or grid.shape[-1] != 2:
                raise ValueError(f"grid must be (B, K, K, 2) with B = {b}, got {tuple(grid.shape)}")
            h, w = grid.shape[1], grid.shape[2]
            pixels = patch_grid_to_pixels(grid, self.intrinsics.width, self.intrinsics.height).reshape(b, -1, 2)
        rays = rays_from_intrinsics(self.intrinsics.to(c2w.device), c2w, pixels)  # (B, N)
        origins, directions = rays.origins.reshape(-1, 3), rays.directions.reshape(-1, 3)
        near, far, _ = intersect_aabb(origins, directions, self.aabb[0], self.aabb[1], min_near=0.0)
        return origins, directions, near, far, rays, (h, w)

    @staticmethod
    def images(out: dict[str, Tensor], rays, size: tuple[int, int]) -> dict[str, Tensor]:
        """Per-ray ``rgb / opacity / depth (t)`` -> ``rgb (B, 3, h, w)``, ``opacity (B, h, w)``, camera
        z-depth ``(B, h, w)``, plus ``samples_evaluated``."""
        h, w = size
        b = rays.origins.shape[0]
        return {"rgb": out["rgb"].reshape(b, h, w, 3).permute(0, 3, 1, 2),
                "depth": (out["depth"] * rays.z_scale.reshape(-1)).reshape(b, h, w),
                "opacity": out["opacity"].reshape(b, h, w), "samples_evaluated": out["samples_evaluated"]}

    def forward(self, z_shape: Tensor, z_app: Tensor, c2w: Tensor, grid: Tensor | None = None,
                raw_noise_std: float = 0.0, generator: torch.Generator | None = None) -> Tensor:
        """Images ``(B, 3, h, w)`` in ``[-1, 1]`` (the discriminator's range); see ``render``."""
        out = self.render(z_shape, z_app, c2w, grid, raw_noise_std=raw_noise_std, generator=generator)
        return out["rgb"] * 2.0 - 1.0


class RadianceGenerator(PosedGenerator):
    """Latent-conditioned radiance field plus its cameras and renderer.

    Args:
        field: a :class:`~anerf.models.fields.mlp_field.RadianceField` with ``shape_dim`` / ``appearance_dim`` set.
        intrinsics, pose_sampler, aabb, background, pose_bank_size: see :class:`PosedGenerator`.
        settings: sampling along the rays (stratified / hierarchical; no occupancy grid: it
            would differ per latent code).
    """

    def __init__(self, field: nn.Module, intrinsics: Intrinsics, pose_sampler: PoseSampler, aabb: Tensor,
                 settings: RenderSettings, background: Tensor | None = None, pose_bank_size: int = 0) -> None:
        if settings.occupancy:
            raise ValueError("RadianceGenerator: occupancy marching needs one fixed scene; use stratified sampling")
        super().__init__(intrinsics, pose_sampler, aabb, settings, background, pose_bank_size)
        self.field = field
        self.shape_dim = int(getattr(field, "shape_dim", 0))
        self.appearance_dim = int(getattr(field, "appearance_dim", 0))

    # ------------------------------------------------------------------ rendering
    def render(self, z_shape: Tensor, z_app: Tensor, c2w: Tensor, grid: Tensor | None = None, *,
               raw_noise_std: float = 0.0, generator: torch.Generator | None = None, training: bool = True,
               chunk: int | None = None) -> dict[str, Tensor]:
        """Render images or patches.

        Args:
            z_shape: ``(B, shape_dim)``; z_app: ``(B, appearance_dim)`` (empty dims allowed).
            c2w: ``(B, 4, 4)`` camera-to-world poses.
            grid: ``(B, K, K, 2)`` normalised patch coordinates (:func:`anerf.geometry.sample_patch_grid`),
                or ``None`` for every pixel of the full image.
            raw_noise_std: density noise (training only).
            generator: randomness of sample jitter and density noise.
            training: jittered samples; ``False``: deterministic sample positions.
            chunk: render at most this many rays at a time (inference; no gradients kept).

        Returns:
            ``rgb (B, 3, h, w)`` in ``[0, 1]``, ``depth (B, h, w)`` expected camera z-depth (0 where
            nothing is hit), ``opacity (B, h, w)``, ``samples_evaluated`` (scalar).
        """
        b = c2w.shape[0]
        origins, directions, near, far, rays, size = self.box_rays(c2w, grid)
        n = rays.origins.shape[1]
        zs = z_shape[:, None, :].expand(b, n, z_shape.shape[-1]).reshape(b * n, -1) if self.shape_dim else None
        za = z_app[:, None, :].expand(b, n, z_app.shape[-1]).reshape(b * n, -1) if self.appearance_dim else None
        field = self.field
        if raw_noise_std > 0:
            field = functools.partial(self.field, raw_noise_std=raw_noise_std, generator=generator)
        renderer, batch = self.renderer(training), RayBundle(origins, directions, near=near, far=far)
        kw = dict(background=self.background, generator=generator, training=training)
        if chunk is None:
            out = renderer.render(batch, conditional_field(field, zs, za), **kw)
        else:
            out = renderer.render_chunked(batch, conditional_field(field, zs, za), chunk, **kw)
        return self.images(out, rays, size)


def copy_for_ema(model: nn.Module) -> nn.Module:
    """A frozen deep copy of ``model`` to hold its exponential moving average."""
    ema = copy.deepcopy(model)
    for p in ema.parameters():
        p.requires_grad_(False)
    return ema


@torch.no_grad()
def ema_update(ema: nn.Module, model: nn.Module, decay: float) -> None:
    """``ema = decay * ema + (1 - decay) * model`` for parameters; buffers are copied."""
    for pe, pm in zip(ema.parameters(), model.parameters()):
        pe.lerp_(pm.detach(), 1.0 - decay)
    for be, bm in zip(ema.buffers(), model.buffers()):
        be.copy_(bm)
