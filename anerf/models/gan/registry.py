"""One way in for every generator: ``--model NAME`` -> (generator, discriminator), and what the rest
of the package may know of a model.

A model registers a :class:`ModelSpec`: two builders, ``build_generator(config, derived) -> nn.Module``
and ``build_discriminator(config) -> nn.Module``; its capabilities (``posed``, ``has_opacity``,
``has_depth``, ``view_dependent_field``); a ``normalize(config)`` hook that sets what the model implies
(applied wherever a config is finalised for training: the command line and
:func:`anerf.train.adversarial.train`); and its config section (``config_section = (key, dataclass)``,
declared beside the generator: ``config.triplane`` is a :class:`~anerf.models.gan.triplane.TriplaneConfig`).
``config`` is a :class:`~anerf.config.GanConfig` (each model reads its own section: ``field`` for the
MLP, ``triplane`` for the tri-planes, ``gan2d_channels`` for the 2D baseline, ``platonic`` / ``hologan``
for those baselines); ``derived`` is the :class:`~anerf.models.gan.settings.GanSettings` the data decided
(pose prior, field of view, box, background, bands, view dependence, pose bank size; see
:func:`anerf.train.adversarial.derive_settings`). The trainer
and the command line ask the spec instead of comparing model names, so a new generator plugs in with
:func:`register_model` and no edit to them.

Generators follow :class:`~anerf.models.gan.generator.RadianceGenerator`'s interface:
``sample_latents``, ``sample_poses``, ``render(z_shape, z_app, c2w, grid, ...) -> {rgb, depth,
opacity, samples_evaluated}`` and ``forward`` (images in ``[-1, 1]``); 2D models return
``depth = opacity = None``.

Pose priors are built by name with :func:`anerf.geometry.make_pose_sampler` (the 3D Chairs prior
``"chairs3d"`` is one of geometry's own), so a saved config rebuilds without importing data.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import torch
from torch import nn

from anerf.models.gan.hologan import HologanConfig
from anerf.models.gan.platonicgan import PlatonicConfig
from anerf.models.gan.settings import GanSettings
from anerf.models.gan.triplane import TriplaneConfig

__all__ = ["ModelSpec", "register_model", "unregister_model", "available_models", "build_models", "build_generator",
           "build_discriminator", "discriminator_resolution", "model_spec", "config_sections"]


def _unchanged(config):
    return config


@dataclass(frozen=True)
class ModelSpec:
    """Builders and capabilities of one ``--model``.

    Attributes:
        posed: the generator renders from cameras (poses, intrinsics, a pose prior).
        has_opacity: its renders carry an ``opacity`` (silhouettes, the opacity / coverage priors, D's alpha).
        has_depth: its renders carry a ``depth`` (3D consistency).
        free_camera: it renders any camera looking at the object, not only the poses of its prior (HoloGAN's
            rotated feature volume is only trained on the prior's azimuth / elevation at its radius).
        view_dependent_field: its field takes view directions, so view dependence is derived from the data.
        normalize: ``normalize(config) -> config``, in place: the settings the model implies (the 2D GAN:
            whole frames, no poses); idempotent, as a saved config already holds its values.
        config_section: ``(config.json key, dataclass)`` of the model's own settings, or ``None``.
    """

    build_generator: Callable[[Any, GanSettings], nn.Module]
    build_discriminator: Callable[[Any], nn.Module]
    description: str
    posed: bool = True
    has_opacity: bool = True
    has_depth: bool = True
    free_camera: bool = True
    view_dependent_field: bool = False
    normalize: Callable[[Any], Any] = _unchanged
    config_section: tuple[str, type] | None = None


_MODELS: dict[str, ModelSpec] = {}


def register_model(name: str, spec: ModelSpec, *, overwrite: bool = False) -> None:
    """Make ``name`` available to ``anerf train --model`` (and its config section to :class:`~anerf.config.GanConfig`)."""
    if name in _MODELS and not overwrite:
        raise ValueError(f"model {name!r} is already registered")
    if spec.config_section is not None:  # two models may share a section, not give one key two classes
        key, cls = spec.config_section
        for other_name, other in _MODELS.items():
            if other_name != name and other.config_section and other.config_section[0] == key \
                    and other.config_section[1] is not cls:
                raise ValueError(f"config section {key!r} is already {other_name!r}'s {other.config_section[1].__name__}")
    _MODELS[name] = spec


def unregister_model(name: str) -> None:
    """Forget the model registered as ``name`` (no error when there is none)."""
    _MODELS.pop(name, None)


def available_models() -> list[str]:
    return sorted(_MODELS)


def config_sections() -> dict[str, type]:
    """``{config.json key: dataclass}`` of the registered models' config sections, in registration order."""
    return {spec.config_section[0]: spec.config_section[1] for spec in _MODELS.values() if spec.config_section}


def model_spec(name: str) -> ModelSpec:
    """The builders registered as ``name`` (``ValueError`` naming the known models otherwise)."""
    if name not in _MODELS:
        raise ValueError(f"unknown model {name!r}; choose one of {available_models()}")
    return _MODELS[name]


def build_generator(config, derived: GanSettings, pose_bank: torch.Tensor | None = None) -> nn.Module:
    """The generator of ``config.model``. With ``derived.pose_bank_size`` (``pose_source =
    "data"``) and ``pose_bank`` (the collection's real poses ``(V, 4, 4)``) the generator draws its
    training poses from them; a run rebuilt from ``config.json`` gets the bank from its checkpoint."""
    G = model_spec(config.model).build_generator(config, derived)
    if derived.pose_bank_size and pose_bank is not None:
        G.set_pose_bank(pose_bank)
    return G


def build_discriminator(config) -> nn.Module:
    """The discriminator of ``config.model``; with ``disc_local_scale`` a
    :class:`~anerf.models.gan.discriminator.TwoScaleDiscriminator` of two of them (whole frames, local patches)."""
    spec = model_spec(config.model)
    if getattr(config, "disc_local_scale", 0.0) > 0:
        from anerf.models.gan.discriminator import TwoScaleDiscriminator

        return TwoScaleDiscriminator(spec.build_discriminator(config), spec.build_discriminator(config))
    return spec.build_discriminator(config)


def build_models(config, derived: GanSettings, pose_bank: torch.Tensor | None = None
                 ) -> tuple[nn.Module, nn.Module]:
    """``(G, D)`` of ``config.model`` (``pose_bank``: see :func:`build_generator`)."""
    return build_generator(config, derived, pose_bank), build_discriminator(config)


def discriminator_resolution(config) -> int:
    """Side of D's inputs: the whole image with ``full_frames``, else the patch."""
    return int(config.resolution if config.full_frames else config.patch_size)


# ----------------------------------------------------------------------------- built-in models
def _camera(config, derived):
    from anerf.geometry import Intrinsics, make_pose_sampler

    res = config.resolution
    intr = Intrinsics.from_fov(derived.fov_x, res, res)
    sampler = make_pose_sampler(derived.pose_prior["name"], **derived.pose_prior["options"])
    bg = derived.background
    return intr, sampler, torch.tensor(derived.aabb), None if bg is None else torch.tensor(bg)


def _patch_discriminator(config) -> nn.Module:
    from anerf.models.gan.discriminator import PatchDiscriminator

    in_channels = 4 if getattr(config, "disc_alpha", False) else 3  # RGB, plus the silhouette
    return PatchDiscriminator(discriminator_resolution(config), in_channels=in_channels,
                              base_channels=config.disc_channels,
                              max_channels=config.disc_max_channels, norm=config.disc_norm,
                              pose_conditioned=bool(getattr(config, "d_pose_conditioned", False)),
                              minibatch_std=int(getattr(config, "disc_minibatch_std", 0)))


def _build_mlp(config, derived) -> nn.Module:
    from anerf.models.fields.mlp_field import RadianceField
    from anerf.models.gan.generator import RadianceGenerator
    from anerf.models.rendering.volume_renderer import RenderSettings

    f = config.field
    field = RadianceField(pos_bands=derived.pos_bands, dir_bands=f.dir_bands, width=f.width, depth=f.depth,
                          skips=tuple(f.skips), color_width=f.color_width,
                          shape_dim=config.shape_dim if config.use_latent else 0,
                          appearance_dim=config.appearance_dim if config.use_latent else 0,
                          view_dependent=derived.view_dependent, density_activation=f.density_activation,
                          coord_scale=derived.coord_scale)
    intr, sampler, aabb, bg = _camera(config, derived)
    settings = RenderSettings(num_samples=config.num_samples, num_importance=config.num_importance,
                              perturb=config.perturb)
    return RadianceGenerator(field, intr, sampler, aabb, settings, background=bg,
                             pose_bank_size=derived.pose_bank_size)


def _build_triplane(config, derived) -> nn.Module:
    from anerf.models.rendering.volume_renderer import RenderSettings
    from anerf.models.gan.triplane import TriplaneDecoder, TriplaneGenerator, TriplaneSynthesis, plane_resolution_for

    t = config.triplane
    shape_dim = config.shape_dim if config.use_latent else 1  # no latent: one constant code
    app_dim = config.appearance_dim if config.use_latent else 0
    res = plane_resolution_for(config.resolution) if t.plane_resolution == "auto" else int(t.plane_resolution)
    synthesis = TriplaneSynthesis(shape_dim, features=t.features, plane_resolution=res,
                                  base_channels=t.base_channels, mapping_width=t.mapping_width,
                                  bounded=t.bounded_planes)
    decoder = TriplaneDecoder(t.features, app_dim, hidden=t.hidden, solid_start=t.solid_start,
                              blob_radius=t.blob_radius, blob_sharpness=t.blob_sharpness)
    intr, sampler, aabb, bg = _camera(config, derived)
    settings = RenderSettings(num_samples=config.num_samples, num_importance=0, perturb=config.perturb)
    return TriplaneGenerator(synthesis, decoder, intr, sampler, aabb, settings, background=bg,
                             shape_dim=shape_dim, appearance_dim=app_dim, latent=config.use_latent,
                             pose_bank_size=derived.pose_bank_size, blob_fade=t.blob_fade,
                             plane_tv=t.plane_tv)


def _build_gan2d(config, derived) -> nn.Module:  # noqa: ARG001 - a 2D GAN needs nothing from the data
    from anerf.models.gan.gan2d import Gan2dGenerator

    return Gan2dGenerator(config.shape_dim, config.appearance_dim, config.resolution, config.gan2d_channels)


def _gan2d_discriminator(config) -> nn.Module:
    from anerf.models.gan.gan2d import ResNetDiscriminator

    return ResNetDiscriminator(resolution=config.patch_size, base_channels=config.gan2d_channels)


def _build_platonicgan(config, derived) -> nn.Module:
    from anerf.models.rendering.volume_renderer import RenderSettings
    from anerf.models.gan.platonicgan import PlatonicGenerator, VoxelSynthesis

    p = config.platonic
    shape_dim, app_dim = config.shape_dim, config.appearance_dim
    synthesis = VoxelSynthesis(shape_dim + app_dim, grid_resolution=p.grid_resolution, base_channels=p.base_channels)
    intr, sampler, aabb, bg = _camera(config, derived)
    settings = RenderSettings(num_samples=config.num_samples, num_importance=0, perturb=config.perturb)
    return PlatonicGenerator(synthesis, intr, sampler, aabb, settings, background=bg, shape_dim=shape_dim,
                             appearance_dim=app_dim, projection=p.projection, density_bias=p.density_bias,
                             pose_bank_size=derived.pose_bank_size)


def _build_hologan(config, derived) -> nn.Module:
    from anerf.models.gan.hologan import HoloGenerator, HoloSynthesis

    h = config.hologan
    shape_dim, app_dim = config.shape_dim, config.appearance_dim
    synthesis = HoloSynthesis(shape_dim + app_dim, resolution=config.resolution, base_channels=h.base_channels,
                              volume_resolution=h.volume_resolution, volume_channels=h.volume_channels,
                              projection_channels=h.projection_channels, image_channels=h.image_channels)
    intr, sampler, aabb, _ = _camera(config, derived)
    return HoloGenerator(synthesis, intr, sampler, aabb, shape_dim=shape_dim, appearance_dim=app_dim,
                         pose_bank_size=derived.pose_bank_size)


def _normalize_gan2d(config):
    """The 2D baseline has no camera: its D sees whole images, and nothing asks for poses or an opacity."""
    config.patch_size = config.resolution
    config.min_scale = config.max_scale = 1.0
    config.pose_source = "prior"
    config.full_frames = True
    config.d_pose_conditioned = False
    config.disc_alpha = False  # nor an opacity for D's silhouette channel
    return config


register_model("mlp", ModelSpec(_build_mlp, _patch_discriminator,
                                "GRAF-style radiance MLP conditioned on shape / appearance codes",
                                view_dependent_field=True))
register_model("triplane", ModelSpec(_build_triplane, _patch_discriminator,
                                     "EG3D-style tri-planes from the shape code, tiny density / colour decoders",
                                     config_section=("triplane", TriplaneConfig)))
register_model("gan2d", ModelSpec(_build_gan2d, _gan2d_discriminator, "2D ResNet GAN baseline (no camera)",
                                  posed=False, has_opacity=False, has_depth=False, free_camera=False,
                                  normalize=_normalize_gan2d))
register_model("platonicgan", ModelSpec(_build_platonicgan, _patch_discriminator,
                                        "Platonic GAN baseline: 3D deconvs to a voxel grid, emission-absorption rendering",
                                        config_section=("platonic", PlatonicConfig)))
register_model("hologan", ModelSpec(_build_hologan, _patch_discriminator,
                                    "HoloGAN baseline: rotated 3D feature volume, projection unit, 2D deconvs (no depth)",
                                    has_opacity=False, has_depth=False, free_camera=False,
                                    config_section=("hologan", HologanConfig)))
