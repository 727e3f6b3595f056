"""The density and colour functions of anerf's models, for mesh extraction (:mod:`anerf.eval.mesh_extraction`).

- :func:`fit_surface_fields`: a supervised fit's :class:`~anerf.models.nerf_model.NeRFModel`:
  the field the final render reads (the fine field when there is one), zero where the occupancy
  grid says empty (the renderer never samples there, so what the field holds there is not part of
  the scene), over the occupancy grid's occupied box (else the scene box), in world coordinates;
- :func:`generator_surface_fields`: one identity ``(z_shape, z_app)`` of a generator, over its
  object box: the MLP radiance generator, the tri-plane generator (planes synthesised once) and the
  Platonic GAN's voxels (the grid synthesised once). The 2D GAN and HoloGAN have no density:
  :class:`NoDensityError` says why.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from anerf.eval.mesh_extraction import ColourFn, DensityFn, level_for_step

__all__ = ["SurfaceFields", "NoDensityError", "fit_surface_fields", "generator_surface_fields", "has_density"]


class NoDensityError(ValueError):
    """The model has no 3D density to extract a surface from."""


@dataclass
class SurfaceFields:
    """What mesh extraction needs of a model: ``density (N, 3) -> (N,)``, ``colour ((N, 3), (N, 3)) -> (N, 3)``,
    the ``(3,)`` corners of the box to sample, and ``step``: the length of one step of the model's own
    renderer (world units), whose opacity-0.5 density :func:`~anerf.eval.mesh_extraction.level_for_step`
    is the surface's level: the level then belongs to the model, not to the extraction's resolution."""

    density: DensityFn
    colour: ColourFn
    box_min: torch.Tensor
    box_max: torch.Tensor
    step: float

    @property
    def level(self) -> float:
        """The density at which one of the renderer's steps reaches opacity 0.5."""
        return level_for_step(self.step)


def fit_surface_fields(model, scene_box: torch.Tensor | None, pad_cells: float = 1.0) -> SurfaceFields:
    """The fields of a fitted ``NeRFModel`` in world coordinates (module docstring); ``scene_box (2, 3)``:
    the run's scene box, sampled when the model has no occupancy grid.

    Raises:
        NoDensityError: the model has no box (NDC runs) or its occupancy grid is empty.
    """
    if model.settings.unbounded:
        raise NoDensityError("a forward-facing (NDC) fit has no closed surface in a box")
    field = model.fine_field if model.fine_field is not None else model.field
    occupancy = model.occupancy
    dev = next(iter([*model.parameters(), *model.buffers()] or [torch.empty(0)])).device
    if occupancy is not None:
        box = occupancy.occupied_box(pad_cells)
        if box is None:
            raise NoDensityError("the occupancy grid has no occupied cell: the fitted field is empty")
        lo, hi = box
    else:
        if scene_box is None:
            raise NoDensityError("the model holds no box to sample (no occupancy grid, no scene box)")
        lo, hi = torch.as_tensor(scene_box)[0], torch.as_tensor(scene_box)[1]

    def density(points: torch.Tensor) -> torch.Tensor:
        points = points.to(dev)
        if occupancy is None:
            return field.density(points).float()
        keep = occupancy.occupied(points)
        sigma = torch.zeros(points.shape[0], device=dev)
        if bool(keep.any()):
            sigma[keep] = field.density(points[keep]).float().reshape(-1)
        return sigma

    def colour(points: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        return field(points.to(dev), dirs.to(dev))[1].float()

    return SurfaceFields(density, colour, lo.detach().cpu().float(), hi.detach().cpu().float(),
                         float(model.settings.step_size))


def has_density(G) -> tuple[bool, str]:
    """Whether generator ``G`` has a 3D density, and if not, why."""
    from anerf.models.gan.gan2d import Gan2dGenerator
    from anerf.models.gan.hologan import HoloGenerator

    if isinstance(G, Gan2dGenerator):
        return False, "the 2D GAN draws images directly: it has no 3D field to extract a surface from"
    if isinstance(G, HoloGenerator):
        return False, ("HoloGAN's 3D volume holds learned features, not a density: its projection unit turns "
                       "them into an image with 2D convolutions, so no surface is defined")
    return True, ""


def generator_surface_fields(G, z_shape: torch.Tensor, z_app: torch.Tensor) -> SurfaceFields:
    """The fields of one identity of generator ``G``: codes ``z_shape (1, S)``, ``z_app (1, A)``.

    Density is zero outside the object box (the generators clip their rays to it).

    Raises:
        NoDensityError: ``G`` is the 2D GAN or HoloGAN.
    """
    from anerf.models.gan.generator import RadianceGenerator
    from anerf.models.gan.platonicgan import PlatonicGenerator, sample_volume
    from anerf.models.gan.triplane import TriplaneGenerator, sample_triplanes

    ok, why = has_density(G)
    if not ok:
        raise NoDensityError(why)
    dev = G.aabb.device
    zs, za = z_shape.reshape(1, -1).to(dev), z_app.reshape(1, -1).to(dev)
    lo, hi = G.aabb[0].detach(), G.aabb[1].detach()
    # the stratified samples' spacing along a ray across the box's longest side
    step = float((hi - lo).max()) / max(1, int(G.settings.num_samples))

    def inside(x: torch.Tensor) -> torch.Tensor:  # x in box coordinates
        return (x.abs() <= 1.0 + 1e-4).all(-1)

    if isinstance(G, TriplaneGenerator):
        with torch.no_grad():
            planes = G.synthesis(zs)
        app = za if G.appearance_dim else None

        def evaluate(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            x = G.box_coordinates(points.to(dev))[None]
            sigma, rgb = G.decoder(sample_triplanes(planes, x), x, app)
            return sigma[0] * inside(x[0]), rgb[0]
    elif isinstance(G, PlatonicGenerator):
        with torch.no_grad():
            volume = G.volume(zs, za)

        def evaluate(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            x = G.box_coordinates(points.to(dev))
            sigma, rgb = G.density_color(sample_volume(volume, x[None])[0].T.float())
            return sigma * inside(x), rgb
    elif isinstance(G, RadianceGenerator):
        def evaluate(points: torch.Tensor, dirs: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
            p = points.to(dev)
            n = p.shape[0]
            s = zs.expand(n, -1) if G.shape_dim else None
            a = za.expand(n, -1) if G.appearance_dim else None
            d = dirs.to(dev) if dirs is not None else torch.zeros_like(p)
            sigma, rgb = G.field(p, d, z_shape=s, z_app=a)
            return sigma.float() * inside(G.box_coordinates(p)), rgb.float()

        return SurfaceFields(lambda p: evaluate(p)[0], lambda p, d: evaluate(p, d)[1], lo.cpu(), hi.cpu(), step)
    else:
        raise NoDensityError(f"{type(G).__name__} has no known density to extract")
    return SurfaceFields(lambda p: evaluate(p)[0].float(), lambda p, d: evaluate(p)[1].float(), lo.cpu(), hi.cpu(),
                         step)
