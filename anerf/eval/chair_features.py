"""A feature space that knows chairs: a small CNN trained to recover procedural chairs' parameters.

FID on MNIST is computed in the penultimate layer of a LeNet trained on MNIST, because Inception
features know nothing about digits. The same holds for chairs on this machine: there are no
pretrained weights to download, and a random network (``random-conv``) sees mean colour, not
opacity or shape (docs/architecture.md: its KID fell 100x while the samples stayed translucent fog). This
module holds a network whose features have to know what a chair looks like, trained
(:mod:`anerf.train.chair_features`) on chairs we can render in any number: the procedural chair
generator of :mod:`anerf.data.meshes.procedural_chairs`. Here: what the network predicts, the
network, its use as the ``"chairs"`` feature space, and reading its weights file.

The targets
-----------
From a picture of a procedural chair (rendered over white from a random viewpoint, see
:mod:`anerf.train.chair_features`) the network predicts the chair's generator parameters:

* **shape** (regression, standardised by the training set's mean / std): seat width, depth,
  thickness, height, corner radius; leg thickness, splay, inset, taper; stretcher height;
  pedestal column / foot radius, foot thickness, star arms; back height, tilt, thickness, width
  ratio, corner radius, gap, slats, rungs; arm height and width (lengths in the units of the
  render -- metres times the sphere normalisation scale, :data:`LENGTH_TARGETS` -- since the size
  of a chair scaled into the unit sphere is not in the picture);
* **style** (classification, cross-entropy): seat shape, base type, leg profile, pedestal foot,
  stretchers, back style, arm rests;
* **colour** (regression): seat, frame and back RGB albedo (vertex colours).

Roughness and metallic are not targets: :class:`~anerf.data.render.MeshRenderer` does not read
``mesh.metadata["pbr"]``, so they are invisible in the renders (a first version that had them
scored R^2 -0.05 and chance accuracy on them).

A parameter counts only where the chair's style uses it (no ``back_slats`` loss for a solid
back, no leg loss under a pedestal, no back colour for a stool): the loss and the held-out metrics
are masked by :func:`chair_targets`' relevance mask, so the network is never asked for what the
picture cannot show. Colours are targets on purpose: the space then sees colour as
well as geometry (a GAN with the right shapes in the wrong colours is not a good GAN).

The network (:class:`ChairNet`)
-------------------------------
Five conv blocks on ``input_size`` (64) px inputs scaled to ``[-1, 1]``: a stride-2 3x3
convolution, then (from the second block on) a stride-1 3x3 convolution, each with batch norm and
ReLU; channels (24, 48, 64, 96, 128) down to 2 x 2 px; global average pool; one fully connected
layer to 128 with batch norm and ReLU -- **the feature** (the analogue of Inception's pool3) --
and one linear layer to all the heads. About 0.5 M parameters (its training:
:mod:`anerf.train.chair_features`).

The weights file
----------------
``torch.save`` of a plain dict (readable with ``weights_only=True``)::

    {"format": "anerf-chair-features", "version": 1, "anerf_version": "...",
     "state_dict": {...},                      # ChairNet
     "meta": {"input_size": 64, "channels": [...], "feature_dim": 128,
              "input_range": [-1.0, 1.0],
              "continuous": [{"name", "group", "mean", "std"}, ...],   # normalisation stats
              "categorical": [{"name", "group", "classes"}, ...],
              "training": {"first_seed", "chairs", "views", "res", "epochs", "seed",
                           "held_out_seeds", "sampler", ...},
              "held_out": {...},                 # metrics on the held-out chairs
              "held_out_32px": {...}}}           # the same through 32 px

written atomically by :func:`anerf.train.chair_features.save_chair_features` (``anerf
make-chair-features --out PATH``) and read by :func:`load_chair_features` /
``make_feature_extractor("chairs", weights=PATH)``, which
raise :class:`ChairFeaturesWeightsError` naming the file when it is missing, unreadable, or not
a chair-features file of this version.

Numbers in this space compare runs with each other, on chair data; they are not comparable with
Inception FIDs, nor across weights files (each file records its training seeds and version).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from anerf.eval.feature_extractor import FeatureExtractor

__all__ = [
    "CHAIR_FEATURES_ENV",
    "CHAIR_FEATURES_FORMAT",
    "CHAIR_FEATURES_VERSION",
    "CATEGORICAL_TARGETS",
    "CONTINUOUS_TARGETS",
    "DEFAULT_CHANNELS",
    "LENGTH_TARGETS",
    "ChairFeatures",
    "ChairFeaturesWeightsError",
    "ChairNet",
    "chair_targets",
    "load_chair_features",
    "split_chair_net_outputs",
]

CHAIR_FEATURES_FORMAT = "anerf-chair-features"
#: Bump when the network, the preprocessing or the targets change: older files are refused.
CHAIR_FEATURES_VERSION = 1
CHAIR_FEATURES_ENV = "ANERF_CHAIR_FEATURES"
DEFAULT_CHANNELS = (24, 48, 64, 96, 128)


class ChairFeaturesWeightsError(ValueError):
    """The chair-features weights file is missing, unreadable or does not fit."""


# ---------------------------------------------------------------------------------------------
# targets
# ---------------------------------------------------------------------------------------------
def _legs(p) -> bool:
    return p.base_type != "pedestal"


def _pedestal(p) -> bool:
    return p.base_type == "pedestal"


def _back(p) -> bool:
    return p.back_style != "none"


def _always(p) -> bool:
    return True


def _field(name: str) -> Callable[[Any], float]:
    return lambda p: float(getattr(p, name))


#: Parameters in metres: targets are these times the mesh's normalisation scale, i.e. in the units
#: of the rendered (sphere-normalised) chair, which the picture determines -- the absolute size
#: of a chair scaled to fit the unit sphere is not visible.
LENGTH_TARGETS = frozenset({
    "seat_width", "seat_depth", "seat_thickness", "seat_height", "leg_thickness", "pedestal_column_radius",
    "foot_radius", "foot_thickness", "back_height", "back_thickness", "arm_height", "arm_width"})


def _channel(name: str, k: int) -> Callable[[Any], float]:
    return lambda p: float(getattr(p, name)[k])


# (name, group, value, relevant): every regression target
CONTINUOUS_TARGETS: tuple[tuple[str, str, Callable[[Any], float], Callable[[Any], bool]], ...] = (
    *((n, "shape", _field(n), _always) for n in ("seat_width", "seat_depth", "seat_thickness", "seat_height")),
    ("seat_corner_radius", "shape", _field("seat_corner_radius"), lambda p: p.seat_shape == "rounded"),
    *((n, "shape", _field(n), _legs) for n in ("leg_thickness", "leg_splay", "leg_inset")),
    ("leg_taper", "shape", _field("leg_taper"), lambda p: _legs(p) and p.leg_profile == "tapered"),
    ("stretcher_height", "shape", _field("stretcher_height"), lambda p: _legs(p) and p.stretchers),
    *((n, "shape", _field(n), _pedestal) for n in ("pedestal_column_radius", "foot_radius")),
    ("foot_thickness", "shape", _field("foot_thickness"), lambda p: _pedestal(p) and p.pedestal_foot == "disc"),
    ("star_arms", "shape", _field("star_arms"), lambda p: _pedestal(p) and p.pedestal_foot == "star"),
    *((n, "shape", _field(n), _back) for n in ("back_height", "back_tilt", "back_thickness", "back_width_ratio")),
    *((n, "shape", _field(n), lambda p: p.back_style == "solid") for n in ("back_corner_radius", "back_gap")),
    ("back_slats", "shape", _field("back_slats"), lambda p: p.back_style == "slatted"),
    ("back_rungs", "shape", _field("back_rungs"), lambda p: p.back_style == "ladder"),
    *((n, "shape", _field(n), lambda p: p.arm_rests and _back(p)) for n in ("arm_height", "arm_width")),
    *((f"seat_color.{c}", "colour", _channel("seat_color", k), _always) for k, c in enumerate("rgb")),
    *((f"frame_color.{c}", "colour", _channel("frame_color", k), _always) for k, c in enumerate("rgb")),
    *((f"back_color.{c}", "colour", _channel("back_color", k), _back) for k, c in enumerate("rgb")),
)


def _categorical():
    from anerf.data.meshes.procedural_chairs import BACK_STYLES, BASE_TYPES, LEG_PROFILES, PEDESTAL_FEET, SEAT_SHAPES

    no_yes = ("no", "yes")
    return (
        ("seat_shape", "style", SEAT_SHAPES, lambda p: p.seat_shape, _always),
        ("base_type", "style", BASE_TYPES, lambda p: p.base_type, _always),
        ("leg_profile", "style", LEG_PROFILES, lambda p: p.leg_profile, _legs),
        ("pedestal_foot", "style", PEDESTAL_FEET, lambda p: p.pedestal_foot, _pedestal),
        ("stretchers", "style", no_yes, lambda p: no_yes[bool(p.stretchers)], _legs),
        ("back_style", "style", BACK_STYLES, lambda p: p.back_style, _always),
        ("arm_rests", "style", no_yes, lambda p: no_yes[bool(p.arm_rests)], _back),
    )


#: (name, group, classes, value, relevant): every classification head
CATEGORICAL_TARGETS = _categorical()


def chair_targets(params: Sequence[Any], scales: Sequence[float] | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Raw targets of ``N`` :class:`~anerf.data.meshes.procedural_chairs.ChairParams`.

    Args:
        params: the chairs.
        scales: each chair's mesh normalisation scale (metres -> rendered units); the
            :data:`LENGTH_TARGETS` are multiplied by it. ``None``: metres.

    Returns:
        ``values (N, C)`` float32 of :data:`CONTINUOUS_TARGETS` (not standardised),
        ``relevant (N, C)`` bool (the chair's style uses that parameter), and
        ``classes (N, K)`` int64 class indices of :data:`CATEGORICAL_TARGETS`, ``-1`` where the
        head does not apply (e.g. ``pedestal_foot`` of a four-legged chair).
    """
    n, c, k = len(params), len(CONTINUOUS_TARGETS), len(CATEGORICAL_TARGETS)
    scales = [1.0] * n if scales is None else [float(x) for x in scales]
    if len(scales) != n:
        raise ValueError(f"need one scale per chair, got {len(scales)} for {n}")
    values = torch.tensor([[f(p) * (sc if name in LENGTH_TARGETS else 1.0) for name, _, f, _ in CONTINUOUS_TARGETS]
                           for p, sc in zip(params, scales)], dtype=torch.float32)
    relevant = torch.tensor([[bool(r(p)) for _, _, _, r in CONTINUOUS_TARGETS] for p in params], dtype=torch.bool)
    classes = torch.tensor([[opts.index(f(p)) if r(p) else -1 for _, _, opts, f, r in CATEGORICAL_TARGETS]
                            for p in params], dtype=torch.long)
    return values.reshape(n, c), relevant.reshape(n, c), classes.reshape(n, k)


# ---------------------------------------------------------------------------------------------
# network and feature extractor
# ---------------------------------------------------------------------------------------------
def _conv_bn(c_in: int, c_out: int, stride: int) -> list[nn.Module]:
    return [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True)]


class ChairNet(nn.Module):
    """The CNN: conv blocks -> global average pool -> FC + BN + ReLU (the feature) -> linear heads.

    Args:
        channels: output channels of each block; every block halves the size (stride-2 3x3
            conv), blocks after the first add a stride-1 3x3 conv; batch norm and ReLU after each.
        feature_dim: width of the feature layer.
        n_outputs: regression outputs + the sum of the heads' class counts.

    Inputs ``(B, 3, S, S)`` in ``[-1, 1]``; :meth:`embed` gives ``(B, feature_dim)`` features,
    ``forward`` the head outputs ``(B, n_outputs)``.
    """

    def __init__(self, channels: Sequence[int] = DEFAULT_CHANNELS, feature_dim: int = 128,
                 n_outputs: int | None = None) -> None:
        super().__init__()
        self.channels = tuple(int(c) for c in channels)
        if not self.channels or min(self.channels) < 1:
            raise ValueError(f"channels must be positive, got {channels}")
        self.feature_dim = int(feature_dim)
        if n_outputs is None:
            n_outputs = len(CONTINUOUS_TARGETS) + sum(len(c[2]) for c in CATEGORICAL_TARGETS)
        layers: list[nn.Module] = []
        c_in = 3
        for i, c in enumerate(self.channels):
            layers += _conv_bn(c_in, c, 2)
            if i > 0:
                layers += _conv_bn(c, c, 1)
            c_in = c
        self.body = nn.Sequential(*layers)
        # batch norm before the ReLU keeps every feature unit alive (about half active)
        self.fc = nn.Linear(c_in, self.feature_dim, bias=False)
        self.fc_bn = nn.BatchNorm1d(self.feature_dim)
        self.head = nn.Linear(self.feature_dim, int(n_outputs))

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 3, S, S)`` in ``[-1, 1]`` -> ``(B, feature_dim)`` non-negative features."""
        return F.relu(self.fc_bn(self.fc(self.body(x).mean(dim=(2, 3)))))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.embed(x))


def _to_input(images: torch.Tensor, size: int) -> torch.Tensor:
    """``(B, 3, H, W)`` in ``[0, 1]`` -> ``(B, 3, size, size)`` in ``[-1, 1]`` (antialiased bilinear)."""
    if images.shape[-2:] != (size, size):
        images = F.interpolate(images, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    return 2.0 * images - 1.0


class ChairFeatures(FeatureExtractor):
    """The ``"chairs"`` feature space: the ``feature_dim`` (128) penultimate features of a trained
    :class:`ChairNet` (see the module docstring).

    Images ``(B, 3, H, W)`` in ``[0, 1]`` of any size are resized to the network's input size
    (bilinear, antialiased; a 32 px GAN sample is upsampled exactly as in training) and scaled to
    ``[-1, 1]``. The network stays in eval mode (batch-norm statistics of the weights file).
    Build it with :meth:`from_weights` or ``make_feature_extractor("chairs", weights=PATH)``.
    """

    default_batch_size = 256

    def __init__(self, net: ChairNet, meta: dict[str, Any]) -> None:
        super().__init__()
        self.name = "chairs"
        self.net = net
        self.meta = meta
        self.input_size = int(meta["input_size"])
        self.dim = int(net.feature_dim)
        self.eval()
        self.requires_grad_(False)

    def train(self, mode: bool = True) -> ChairFeatures:
        return super().train(False)  # never trains: keep the batch-norm statistics

    def features(self, images: torch.Tensor) -> torch.Tensor:
        return self.net.embed(_to_input(images, self.input_size))

    def predict(self, images: torch.Tensor) -> list[dict[str, Any]]:
        """The network's guess of each image's chair parameters (a dict per image): the
        continuous targets in their units, the heads' most likely class names."""
        with torch.no_grad():
            out = self.net(_to_input(images.to(self.device).float(), self.input_size)).cpu()
        reg, logits = split_chair_net_outputs(out, self.meta)
        cont, cats = self.meta["continuous"], self.meta["categorical"]
        preds = []
        for i in range(out.shape[0]):
            d: dict[str, Any] = {c["name"]: float(reg[i, j]) * c["std"] + c["mean"] for j, c in enumerate(cont)}
            for k, c in enumerate(cats):
                d[c["name"]] = c["classes"][int(logits[k][i].argmax())]
            preds.append(d)
        return preds

    @classmethod
    def from_weights(cls, path: str | Path, device: torch.device | str = "cpu") -> ChairFeatures:
        return load_chair_features(path, device=device)

    def extra_repr(self) -> str:
        return f"name={self.name!r}, dim={self.dim}, input_size={self.input_size}"


def split_chair_net_outputs(out: torch.Tensor, meta: dict[str, Any]) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """A :class:`ChairNet`'s outputs ``(B, n_outputs)`` as the regression outputs ``(B, C)`` and one
    ``(B, classes)`` logits tensor per head, in the order of ``meta["continuous"]`` / ``meta["categorical"]``."""
    n_reg = len(meta["continuous"])
    logits, start = [], n_reg
    for c in meta["categorical"]:
        logits.append(out[:, start:start + len(c["classes"])])
        start += len(c["classes"])
    return out[:, :n_reg], logits


# ---------------------------------------------------------------------------------------------
# weights file
# ---------------------------------------------------------------------------------------------
def _how_to_make(p: Path) -> str:
    return (f"make it with `anerf make-chair-features --out {p}` and pass it with --feature-weights PATH "
            f"(or weights=PATH in Python, or the environment variable {CHAIR_FEATURES_ENV}=PATH); "
            "nothing is downloaded")


def load_chair_features(path: str | Path, device: torch.device | str = "cpu") -> ChairFeatures:
    """Read a weights file of :func:`anerf.train.chair_features.save_chair_features` into a :class:`ChairFeatures`.

    Raises:
        ChairFeaturesWeightsError: the file is missing, not a torch file, not a chair-features
            file, of another version, or its tensors do not fit the network it describes -- the
            message names the file.
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise ChairFeaturesWeightsError(f"chair-features weights file {p} does not exist; {_how_to_make(p)}")
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for foreign files
        raise ChairFeaturesWeightsError(
            f"{p} is not a readable torch weights file ({type(exc).__name__}: {exc}); {_how_to_make(p)}") from exc
    if not isinstance(obj, dict) or obj.get("format") != CHAIR_FEATURES_FORMAT:
        raise ChairFeaturesWeightsError(
            f"{p} is not a chair-features weights file (no format {CHAIR_FEATURES_FORMAT!r}: a plain state dict "
            f"or another network's weights?); {_how_to_make(p)}")
    if obj.get("version") != CHAIR_FEATURES_VERSION:
        raise ChairFeaturesWeightsError(
            f"{p} is chair-features version {obj.get('version')!r}, this anerf reads version "
            f"{CHAIR_FEATURES_VERSION}; remake it: {_how_to_make(p)}")
    meta, state = obj.get("meta"), obj.get("state_dict")
    try:
        n_out = len(meta["continuous"]) + sum(len(c["classes"]) for c in meta["categorical"])
        with torch.device("meta"):
            ref = ChairNet(meta["channels"], meta["feature_dim"], n_out)
        int(meta["input_size"])
    except Exception as exc:  # noqa: BLE001 - any malformed metadata
        raise ChairFeaturesWeightsError(f"{p} has malformed chair-features metadata "
                                        f"({type(exc).__name__}: {exc}); {_how_to_make(p)}") from exc
    if not isinstance(state, dict):
        raise ChairFeaturesWeightsError(f"{p} has no state dict; {_how_to_make(p)}")
    expected = ref.state_dict()
    missing, unexpected = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
    wrong = sorted(k for k in expected if k in state and tuple(state[k].shape) != tuple(expected[k].shape))
    if missing or unexpected or wrong:
        raise ChairFeaturesWeightsError(
            f"{p} does not fit the network its metadata describes (missing {missing[:3]}, unexpected "
            f"{unexpected[:3]}, wrong shape {wrong[:3]}); {_how_to_make(p)}")
    net = ChairNet(meta["channels"], meta["feature_dim"], n_out)
    net.load_state_dict(state)
    meta = {**meta, "path": str(p), "version": obj["version"], "anerf_version": obj.get("anerf_version")}
    return ChairFeatures(net, meta).to(device)
