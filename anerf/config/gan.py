"""The schema of ``anerf train``: :class:`GanConfig`.

A generator's own settings live in its config section, declared beside the generator and registered
with it (``ModelSpec(..., config_section=("triplane", TriplaneConfig))`` in
:mod:`anerf.models.gan.registry`): :class:`GanConfig` holds one instance of every registered section in
:attr:`GanConfig.sections`, reads and sets them as attributes (``config.triplane.features``), and writes
each as a top-level key of ``config.json`` (``"triplane"``, ``"platonic"``, ``"hologan"``), so a new
generator adds its section without an edit here, in the command line or in the trainer.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import asdict, dataclass
from dataclasses import field as dc_field
from typing import Any

from anerf.config.checks import (DENSITY_ACTIVATIONS, check_auto_bool, check_band, check_betas, check_budget,
                                 check_choice, check_fraction, check_int, check_positive, check_seed,
                                 check_setting_types, parse_augment_policy)
from anerf.config.fit import FieldConfig

__all__ = ["GanConfig", "section_types", "section_class", "gan_config_of"]


def section_types() -> dict[str, type]:
    """``{config.json key: dataclass}`` of the generators' config sections, in registration order."""
    # the one import of models by config (tests/test_layering.py): the registry says which sections exist
    from anerf.models.gan.registry import config_sections

    types = config_sections()
    clash = set(types) & _FIELDS
    if clash:
        raise ValueError(f"config sections {sorted(clash)} have the names of GanConfig settings")
    return types


def section_class(class_name: str) -> type:
    """The registered section dataclass called ``class_name`` (``"TriplaneConfig"``); ``AttributeError`` if none."""
    for cls in section_types().values():
        if cls.__name__ == class_name:
            return cls
    raise AttributeError(class_name)


@dataclass
class GanConfig:
    """Adversarial training of the 3D-aware generator (``anerf train``); GRAF defaults.

    The generator field takes ``[gamma(x), z_shape]`` in its trunk and ``z_app`` in its colour
    head; the discriminator sees ``patch_size`` x ``patch_size`` patches whose scale is drawn
    in ``[s_min(step), max_scale]`` with ``s_min = max(min_scale, max_scale * exp(-3 *
    (step // 1000) * scale_anneal))`` (GRAF's schedule), and the density noise decays linearly
    to 0 over ``density_noise_steps``. The generators' own sections (``triplane``, ``platonic``,
    ``hologan``, ...) are keyword arguments and attributes like the fields (module docstring).
    """

    preset: str = "chairs64"
    model: str = "mlp"  # a name of anerf.models.gan.registry: mlp (GRAF-like), triplane, gan2d, platonicgan, hologan
    resolution: int = 64
    field: FieldConfig = dc_field(default_factory=lambda: FieldConfig(
        pos_bands=10, dir_bands=4, width=256, depth=8, skips=(), color_width=128, view_dependent=True))
    shape_dim: int = 128
    appearance_dim: int = 128
    num_samples: int = 64
    num_importance: int = 0
    patch_size: int = 32
    min_scale: float = 0.25
    max_scale: float = 1.0
    scale_anneal: float = 0.0025
    density_noise: float = 1.0
    density_noise_steps: int = 5000
    pe_warmup_steps: int = 0  # coarse-to-fine positional encoding (BARF window) over this many steps
    # Schedules sized to the run: fractions of the planned images (iters x batch, or the time budget x
    # the measured image rate); when set they replace the step counts above.
    pe_warmup_fraction: float | None = None
    density_noise_fraction: float | None = None
    # the generators' sections {name: dataclass instance}, every registered one (filled in __post_init__)
    sections: dict[str, Any] = dc_field(default_factory=dict, metadata={"setting": False})
    full_frames: bool = False  # the discriminator sees whole images (no patch lattice); patch_size = resolution
    blur_sigma: float = 0.0  # px: Gaussian blur of D's inputs (real and fake) at the start (EG3D) ...
    blur_fraction: float = 0.33  # ... faded out linearly over this fraction of the planned images
    pose_source: str = "prior"  # "prior" (the pose sampler) or "data" (uniform over the real poses)
    opacity_prior: float = 0.0  # weight of mean 4 o (1 - o) over rendered pixels (pushes opacity to 0 or 1) ...
    opacity_prior_fraction: float = 0.5  # ... ramped in linearly over this fraction of the run
    # weight of (mean opacity of G's batch - the real images' foreground fraction)^2: the data says how
    # much of the frame objects cover, so neither an empty box nor one filled with background-coloured
    # density (which D cannot see) is free (posed data with a known background only)
    coverage_prior: float = 0.0
    # weight of MSGAN's mode-seeking term 1 / (mean |G(z1) - G(z2)| / |z1 - z2|) on G's RGB and opacity
    # (pairs within the batch): distinct codes must give distinct objects (0: off)
    mode_seeking: float = 0.0
    d_pose_conditioned: bool = False  # projection discriminator conditioned on the camera pose (EG3D)
    disc_minibatch_std: int = 0  # StyleGAN's minibatch-std channel in D (group size; 0: off)
    disc_alpha: bool = False  # D also sees the silhouette: real masks / rendered opacity as a 4th channel (GET3D)
    # DiffAugment of D's inputs, real and fake alike: "translation", "cutout" or both ("translation,cutout"); "" off
    disc_augment: str = ""
    # A second D, as large as D, judging local patches at a finer pixel density (EG3D's second look at the
    # image, EpiGRAF's patches): resolution x resolution patches spanning disc_local_scale of the image, so
    # rays resolution / disc_local_scale px apart, the real ones cut from the images at that resolution; D
    # itself still sees whole frames at resolution (full frames only; 0: off)
    disc_local_scale: float = 0.0
    disc_local_weight: float = 1.0  # weight of the local D's term in G's loss
    # fraction of the run's planned images before the local D comes in (a 32 -> 64 schedule: the cheap whole-frame
    # steps shape the objects first, the local D sharpens them after; a time-budgeted run plans its images at the
    # whole-frame rate, so the switch falls at this fraction of the minutes; 0: from the start)
    disc_local_start: float = 0.0
    # fraction of the run after disc_local_start over which the local term's weight in G's loss rises linearly
    # from 0 to disc_local_weight (progressive GANs' fade-in; the local D itself learns from the start on, so G
    # meets a trained judge gently instead of all at once); 0: the full weight at once
    disc_local_ramp: float = 0.0
    # fraction of each batch's objects the local D sees up close (fakes and reals alike, the first of this rank's
    # share; at least one): below 1 the second render costs that fraction of a frame's (a speed / quality trade)
    disc_local_fraction: float = 1.0
    # weight of the opacity prior on the local patches G renders, as a multiple of the frames' scheduled
    # opacity_prior: the frames' prior acts at resolution, so edges stay a pixel wide there and two pixels
    # wide at the local D's density; this prior sharpens them at that density (0: off)
    disc_local_opacity_prior: float = 0.0
    perturb: bool = True  # jittered sample positions along rays (False: deterministic, e.g. for tests)
    disc_channels: int = 64
    disc_max_channels: int = 512
    disc_norm: str = "spectral"
    gan2d_channels: int = 64  # 2D baseline only
    optimizer: str = "rmsprop"  # or "adam"
    adam_betas: tuple[float, float] = (0.0, 0.99)
    lr_g: float = 5e-4
    lr_d: float = 1e-4
    r1_weight: float = 10.0  # loss += r1_weight * E ||grad_x D(x)||^2 (GAN_stability / GRAF convention)
    r1_every: int = 1  # lazy R1: every k-th D step, weight x k
    # D steps only while D's accuracy on the step's real + fake batch (logit > 0 real, < 0 fake) is at most
    # this (Platonic GAN's recipe; None: every step); the accuracy is all-reduced, so every rank agrees
    d_accuracy_gate: float | None = None
    g_steps: int = 1  # G steps per D step (HoloGAN: 2), each on fresh latents and poses
    batch_size: int = 8
    ema_decay: float = 0.999
    # EG3D / StyleGAN2 EMA in images: half-life min(ema_kimg * 1000, ema_rampup * images seen); None: ema_decay
    ema_kimg: float | None = None
    ema_rampup: float = 0.05
    use_positional_encoding: bool = True  # ablation: --no-positional-encoding (raw xyz, 0 bands)
    use_latent: bool = True  # ablation: --no-latent (one shared field)
    adversarial: bool = True  # ablation: --no-adversarial (MSE to real views at their poses; posed data only)
    precision: str = "fp32"  # or "bf16": autocast of G's field (bench: reproduce/README.md, precision table)
    compile: bool = False  # torch.compile of G's field
    iters: int | None = 200_000  # None: no iteration bound (the time budget `minutes` ends the run)
    minutes: float | None = None
    # the camera model, when the preset knows it better than the data layout does (None: the data's;
    # image folders: a Gaussian about the frontal view at 12 deg): a make_pose_sampler spec
    # {"name", "options"} and the horizontal field of view in degrees
    pose_prior: dict[str, Any] | None = None
    fov_deg: float | None = None
    log_every: int = 50
    sample_every: int = 500
    eval_every: int = 1000  # KID / MMD of EMA samples vs real images
    eval_samples: int = 256
    # shape metrics at each evaluation: COV / MMD / 1-NNA of this many identities meshed on a grid of
    # eval_shape_resolution cells against as many real meshes (prepared collections; 0: none)
    eval_shapes: int = 16
    eval_shape_resolution: int = 48
    checkpoint_every: int = 500
    max_images: int | None = None
    render_chunk: int = 16384
    # training renders in chunks of this many images (0: the whole batch at once); same losses, smaller tensors
    train_chunk_images: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        types = section_types()
        given = dict(self.sections)
        unknown = set(given) - set(types)
        if unknown:
            raise ValueError(f"GanConfig: unknown config sections {sorted(unknown)} (registered: {sorted(types)})")
        filled = {}
        for name, cls in types.items():
            value = given.get(name)
            filled[name] = cls() if value is None else cls(**value) if isinstance(value, dict) else value
        self.sections = filled

    def __getattr__(self, name: str) -> Any:  # only for names that are not fields: the sections
        sections = self.__dict__.get("sections")
        if sections is not None and name in sections:
            return sections[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __setattr__(self, name: str, value: Any) -> None:
        sections = self.__dict__.get("sections")
        if sections is not None and name in sections:
            sections[name] = value
        else:
            object.__setattr__(self, name, value)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (``config.json``): every field, and every section as a top-level key in its place."""
        out: dict[str, Any] = {}
        for key, value in asdict(self).items():
            out.update(value if key == "sections" else {key: value})
        return out

    @property
    def local_resolution(self) -> int:
        """Size of the images the local discriminator's real patches are cut from (0: no local D)."""
        return round(self.resolution / self.disc_local_scale) if self.disc_local_scale > 0 else 0

    def validate(self, min_iters: int = 0) -> GanConfig:
        """Check the settings; returns the config. Raises ``ValueError`` naming the field at fault
        (``GanConfig.patch_size: ...``); each section checks its own (``validate(where)``). ``min_iters``:
        the least iteration bound (0: a run that only writes its initial state; the command line asks 1).
        Whether ``model`` is registered is the registry's check."""
        w = "GanConfig"
        check_setting_types(w, self)
        check_seed(f"{w}.seed", self.seed)
        if self.field.pos_bands == "auto":  # derived from a fit's pixel footprint; a generator has no data views
            raise ValueError(f"{w}.field.pos_bands: 'auto' is for anerf fit only; give a number of bands")
        check_budget(w, self.iters, self.minutes, min_iters=min_iters)
        if self.minutes is not None and not math.isfinite(self.minutes):
            raise ValueError(f"{w}.minutes: must be a finite number > 0, got {self.minutes}")
        for name in ("resolution", "patch_size", "num_samples", "batch_size", "r1_every", "g_steps", "log_every",
                     "sample_every", "checkpoint_every", "render_chunk", "disc_channels", "disc_max_channels",
                     "gan2d_channels"):
            check_int(f"{w}.{name}", getattr(self, name), minimum=1)
        check_int(f"{w}.eval_samples", self.eval_samples, minimum=2)  # the KID needs two samples
        check_int(f"{w}.eval_shape_resolution", self.eval_shape_resolution, minimum=8)
        for name in ("shape_dim", "appearance_dim", "num_importance", "eval_every", "eval_shapes", "pe_warmup_steps",
                     "density_noise_steps", "disc_minibatch_std", "train_chunk_images"):
            check_int(f"{w}.{name}", getattr(self, name), minimum=0)
        if self.resolution < 4:
            raise ValueError(f"{w}.resolution: must be >= 4, got {self.resolution}")
        if not self.full_frames and self.patch_size > self.resolution:  # full frames: D sees whole images
            raise ValueError(f"{w}.patch_size: {self.patch_size} is larger than the images ({w}.resolution "
                             f"{self.resolution})")
        if not 0.0 < self.min_scale <= self.max_scale <= 1.0:
            raise ValueError(f"{w}.min_scale / max_scale: need 0 < min_scale <= max_scale <= 1, got "
                             f"{self.min_scale} / {self.max_scale}")
        check_choice(f"{w}.optimizer", self.optimizer, ("rmsprop", "adam"))
        check_choice(f"{w}.pose_source", self.pose_source, ("prior", "data"))
        check_choice(f"{w}.disc_norm", self.disc_norm, ("spectral", "instance", "spectral+instance", "none"))
        check_choice(f"{w}.precision", self.precision, ("fp32", "bf16"))
        check_choice(f"{w}.field.density_activation", self.field.density_activation, DENSITY_ACTIVATIONS)
        check_band(f"{w}.field.pos_bands", self.field.pos_bands)
        check_auto_bool(f"{w}.field.view_dependent", self.field.view_dependent)
        for name, section in self.sections.items():
            if hasattr(section, "validate"):
                section.validate(f"{w}.{name}")
        check_betas(f"{w}.adam_betas", self.adam_betas)
        for name in ("lr_g", "lr_d"):
            check_positive(f"{w}.{name}", getattr(self, name), finite=True)
        for name in ("r1_weight", "density_noise", "blur_sigma", "opacity_prior", "coverage_prior", "mode_seeking",
                     "scale_anneal"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{w}.{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("pe_warmup_fraction", "density_noise_fraction", "blur_fraction", "opacity_prior_fraction",
                     "ema_decay"):
            check_fraction(f"{w}.{name}", getattr(self, name))
        if self.pose_prior is not None and (not isinstance(self.pose_prior, dict) or set(self.pose_prior)
                                            != {"name", "options"}):
            raise ValueError(f"{w}.pose_prior: expected {{'name': ..., 'options': {{...}}}} or None, "
                             f"got {self.pose_prior!r}")
        parse_augment_policy(self.disc_augment, f"{w}.disc_augment")
        if not 0.0 <= self.disc_local_scale < 1.0:
            raise ValueError(f"{w}.disc_local_scale: must lie in [0, 1) (0: no local discriminator), got "
                             f"{self.disc_local_scale}")
        if not self.disc_local_weight >= 0.0:
            raise ValueError(f"{w}.disc_local_weight: must be >= 0, got {self.disc_local_weight}")
        if not 0.0 <= self.disc_local_start < 1.0:
            raise ValueError(f"{w}.disc_local_start: must lie in [0, 1) (a fraction of the run), got "
                             f"{self.disc_local_start}")
        if self.disc_local_start > 0 and self.disc_local_scale <= 0:
            raise ValueError(f"{w}.disc_local_start: schedules the local discriminator, which is off "
                             f"(set {w}.disc_local_scale, e.g. 0.5)")
        if not 0.0 <= self.disc_local_ramp <= 1.0 - self.disc_local_start:
            raise ValueError(f"{w}.disc_local_ramp: must lie in [0, 1 - disc_local_start] = [0, "
                             f"{1.0 - self.disc_local_start:g}] (a fraction of the run), got {self.disc_local_ramp}")
        if not 0.0 < self.disc_local_fraction <= 1.0:
            raise ValueError(f"{w}.disc_local_fraction: must lie in (0, 1] (a fraction of the batch), got "
                             f"{self.disc_local_fraction}")
        if not self.disc_local_opacity_prior >= 0.0:
            raise ValueError(f"{w}.disc_local_opacity_prior: must be >= 0, got {self.disc_local_opacity_prior}")
        if self.disc_local_opacity_prior > 0 and self.disc_local_scale <= 0:
            raise ValueError(f"{w}.disc_local_opacity_prior: acts on the local discriminator's patches, which is off "
                             f"(set {w}.disc_local_scale, e.g. 0.5)")
        if self.disc_local_ramp > 0 and self.disc_local_scale <= 0:
            raise ValueError(f"{w}.disc_local_ramp: ramps the local discriminator's term, which is off "
                             f"(set {w}.disc_local_scale, e.g. 0.5)")
        if self.disc_local_scale > 0:
            if not self.full_frames:
                raise ValueError(f"{w}.disc_local_scale: the local discriminator complements a whole-frame D "
                                 f"(set {w}.full_frames=true, or disc_local_scale=0 with patches)")
            local = self.resolution / self.disc_local_scale
            if abs(local - round(local)) > 1e-6:
                raise ValueError(f"{w}.disc_local_scale: resolution / disc_local_scale must be a whole number of "
                                 f"pixels (the local patches' image size), got {self.resolution} / "
                                 f"{self.disc_local_scale} = {local:g}")
        gate = self.d_accuracy_gate  # D's accuracy is in [0, 1]: a gate below 0 never steps D, 1 always does
        if gate is not None and (isinstance(gate, bool) or not isinstance(gate, (int, float)) or not math.isfinite(gate)):
            raise ValueError(f"{w}.d_accuracy_gate: must be a number or None, got {gate!r}")
        if self.fov_deg is not None and not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"{w}.fov_deg: must lie in (0, 180) degrees, got {self.fov_deg}")
        check_setting_types(w, self, finite=True)
        return self


def _sections_as_keywords(init):
    """GanConfig(triplane=TriplaneConfig(...), ...): section keywords go into ``sections``."""

    @functools.wraps(init)
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        names = section_types()
        given = dict(kwargs.pop("sections", None) or {})
        for name in [k for k in kwargs if k in names]:
            given[name] = kwargs.pop(name)
        init(self, *args, sections=given, **kwargs)

    return __init__


GanConfig.__init__ = _sections_as_keywords(GanConfig.__init__)  # type: ignore[method-assign]

#: GanConfig's own fields (the sections aside)
_FIELDS = frozenset(f.name for f in dataclasses.fields(GanConfig)) - {"sections"}


def gan_config_of(d: dict[str, Any]) -> GanConfig:
    """The :class:`GanConfig` of a plain dict (:meth:`GanConfig.to_dict`'s form; lists for tuples).

    Raises:
        ValueError: naming keys that are neither a setting nor a registered section.
    """
    d = dict(d)
    types = section_types()
    unknown = set(d) - _FIELDS - set(types)
    if unknown:
        raise ValueError(f"config has unknown keys: {sorted(unknown)}")
    fld = FieldConfig(**d.pop("field", {}))
    fld.skips = tuple(fld.skips)
    if "adam_betas" in d:
        d["adam_betas"] = tuple(d["adam_betas"])
    if isinstance(d.get("pose_prior"), dict):
        d["pose_prior"] = dict(d["pose_prior"])
    sections = {name: cls(**d.pop(name)) for name, cls in types.items() if name in d}
    return GanConfig(field=fld, sections=sections, **d)
