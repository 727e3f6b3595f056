"""Image feature extractors for the generative metrics of :mod:`anerf.eval.gan_metrics`.

Every extractor is a :class:`~anerf.eval.feature_extractor.FeatureExtractor`: an ``nn.Module`` with a
``name``, a feature dimension ``dim`` and ``extractor(images, batch_size=None) -> (B, dim)`` float32, where
``images`` are ``(B, 3, H, W)`` in ``[0, 1]`` of any size (``uint8`` is divided by 255). Images are moved
to the module's device in batches of ``batch_size`` and run without gradients; the features come
back on the module's device.

``FEATURE_SPACES``:

* ``"inception"`` -- the Inception-v3 network of the FID (Heusel et al. 2017) in the layout of
  pytorch-fid's ``FIDInceptionV3``: bilinear resize to 299 x 299, inputs scaled to ``[-1, 1]``,
  2048-d ``pool3`` features. It is defined here (torchvision cannot be imported beside this
  torch), its ``state_dict`` keys and shapes are those of pytorch-fid's weights file
  ``pt_inception-2015-12-05-6726825d.pth``, which must be given as a path: nothing is ever
  downloaded. Only with those weights are FIDs comparable with published ones.
* ``"random-conv"`` -- a fixed-seed random convolutional network (the offline default): 4 strided
  convolutions on 64 x 64 inputs, mean and standard deviation of the last 4 x 4 feature maps
  (512-d).
  Random features are known to separate distributions usefully (they are what an untrained
  discriminator sees), but the numbers are NOT comparable with published FIDs, nor across seeds.
* ``"pixels"`` -- area-downsampled 16 x 16 RGB pixels, flattened (768-d): a transparent,
  parameter-free baseline.
* ``"chairs"`` -- a feature space that knows chairs (as FID on MNIST uses a LeNet): the 128-d
  penultimate layer of a small CNN trained to recover procedural chairs' generator parameters
  (:mod:`anerf.eval.chair_features`). Its weights file is made on this machine by
  ``anerf make-chair-features --out PATH`` and given as a path (or ``ANERF_CHAIR_FEATURES``):
  nothing is ever downloaded.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from anerf.eval.feature_extractor import FeatureExtractor

__all__ = [
    "FEATURE_SPACES",
    "INCEPTION_WEIGHTS_ENV",
    "INCEPTION_WEIGHTS_FILE",
    "INCEPTION_WEIGHTS_URL",
    "InceptionFeatures",
    "InceptionWeightsError",
    "PixelFeatures",
    "RandomConvFeatures",
    "load_inception_state_dict",
    "make_feature_extractor",
]

FEATURE_SPACES: tuple[str, ...] = ("inception", "random-conv", "pixels", "chairs")

INCEPTION_WEIGHTS_FILE = "pt_inception-2015-12-05-6726825d.pth"
INCEPTION_WEIGHTS_URL = f"https://github.com/mseitzer/pytorch-fid/releases/download/fid_weights/{INCEPTION_WEIGHTS_FILE}"
INCEPTION_WEIGHTS_ENV = "ANERF_INCEPTION_WEIGHTS"


class InceptionWeightsError(ValueError):
    """The FID Inception weights are missing, unreadable or do not fit the network."""


# ---------------------------------------------------------------------------------------------
# pixels
# ---------------------------------------------------------------------------------------------
class PixelFeatures(FeatureExtractor):
    """Area-averaged ``size x size`` RGB pixels, flattened channel-major (``(B, 3 * size^2)``).

    ``adaptive_avg_pool2d`` averages exactly the input pixels that fall in each output cell
    (box filter); for sizes that are multiples of ``size`` these are disjoint blocks.
    """

    def __init__(self, size: int = 16) -> None:
        super().__init__()
        if int(size) < 1:
            raise ValueError(f"size must be positive, got {size}")
        self.size = int(size)
        self.name = "pixels"
        self.dim = 3 * self.size * self.size

    def features(self, images: torch.Tensor) -> torch.Tensor:
        return F.adaptive_avg_pool2d(images, self.size).flatten(1)


# ---------------------------------------------------------------------------------------------
# random conv net
# ---------------------------------------------------------------------------------------------
class RandomConvFeatures(FeatureExtractor):
    """A fixed random convolutional network: the offline default feature space.

    Inputs are resized to ``input_size`` (bilinear, antialiased) and scaled to ``[-1, 1]``; one
    4 x 4 convolution of stride 2 per entry of ``channels`` (four by default) with
    LeakyReLU(0.2) follows; the features are the spatial mean and standard deviation of each
    channel of the last map (4 x 4 pixels by default; ``2 * channels[-1]`` dims, 512 by
    default). Weights are He-normal, biases 0, drawn from a ``torch.Generator`` seeded with
    ``seed`` on the CPU, so they are identical on every device and independent of the global
    RNG. They are buffers, not parameters (never trained).

    Not comparable with published (Inception) FIDs, nor across seeds or architectures: use it
    to compare models with each other under one configuration.
    """

    def __init__(self, seed: int = 0, input_size: int = 64,
                 channels: tuple[int, ...] = (32, 64, 128, 256)) -> None:
        super().__init__()
        if int(input_size) < 2 ** len(channels):
            raise ValueError(f"input_size {input_size} is too small for {len(channels)} stride-2 layers")
        self.seed = int(seed)
        self.input_size = int(input_size)
        self.channels = tuple(int(c) for c in channels)
        self.name = "random-conv"
        self.dim = 2 * self.channels[-1]
        g = torch.Generator().manual_seed(self.seed)
        c_in = 3
        for i, c in enumerate(self.channels):
            fan_in = c_in * 16
            # He init for LeakyReLU(0.2) keeps the activation scale about constant with depth
            std = math.sqrt(2.0 / (1.0 + 0.2**2) / fan_in)
            self.register_buffer(f"weight{i}", torch.randn(c, c_in, 4, 4, generator=g) * std)
            c_in = c

    def features(self, images: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(images, size=(self.input_size, self.input_size), mode="bilinear",
                          align_corners=False, antialias=True)
        x = 2.0 * x - 1.0
        for i in range(len(self.channels)):
            x = F.leaky_relu(F.conv2d(x, getattr(self, f"weight{i}"), stride=2, padding=1), 0.2)
        flat = x.flatten(2)
        return torch.cat([flat.mean(-1), flat.std(-1, correction=0)], 1)

    def extra_repr(self) -> str:
        return f"name={self.name!r}, dim={self.dim}, seed={self.seed}, input_size={self.input_size}"


# ---------------------------------------------------------------------------------------------
# the FID Inception-v3
# ---------------------------------------------------------------------------------------------
class _ConvBN(nn.Module):
    """Convolution without bias, batch norm (eps 1e-3, as TensorFlow), ReLU.

    Submodules ``conv`` and ``bn``: the ``<block>.conv.weight`` / ``<block>.bn.*`` keys."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int | tuple[int, int],
                 stride: int = 1, padding: int | tuple[int, int] = 0) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, kernel_size, stride=stride, padding=padding, bias=False)
        self.bn = nn.BatchNorm2d(c_out, eps=0.001)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(self.conv(x)))


def avg_pool_no_pad(x: torch.Tensor) -> torch.Tensor:
    # TensorFlow's average pool, used by the FID graph, divides by the number of *real* pixels
    # under the window at the border (torchvision's InceptionA/C/E count the zero padding)
    return F.avg_pool2d(x, kernel_size=3, stride=1, padding=1, count_include_pad=False)


class _BlockA(nn.Module):
    """35 x 35 block (``Mixed_5b/c/d``): 1x1, 5x5, double 3x3 and pool branches -> 224 + pool_features."""

    def __init__(self, c_in: int, pool_features: int) -> None:
        super().__init__()
        self.branch1x1 = _ConvBN(c_in, 64, 1)
        self.branch5x5_1 = _ConvBN(c_in, 48, 1)
        self.branch5x5_2 = _ConvBN(48, 64, 5, padding=2)
        self.branch3x3dbl_1 = _ConvBN(c_in, 64, 1)
        self.branch3x3dbl_2 = _ConvBN(64, 96, 3, padding=1)
        self.branch3x3dbl_3 = _ConvBN(96, 96, 3, padding=1)
        self.branch_pool = _ConvBN(c_in, pool_features, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b5 = self.branch5x5_2(self.branch5x5_1(x))
        b3 = self.branch3x3dbl_3(self.branch3x3dbl_2(self.branch3x3dbl_1(x)))
        return torch.cat([self.branch1x1(x), b5, b3, self.branch_pool(avg_pool_no_pad(x))], 1)


class _BlockB(nn.Module):
    """Grid reduction 35 -> 17 (``Mixed_6a``): strided 3x3, double 3x3 and max-pool branches."""

    def __init__(self, c_in: int) -> None:
        super().__init__()
        self.branch3x3 = _ConvBN(c_in, 384, 3, stride=2)
        self.branch3x3dbl_1 = _ConvBN(c_in, 64, 1)
        self.branch3x3dbl_2 = _ConvBN(64, 96, 3, padding=1)
        self.branch3x3dbl_3 = _ConvBN(96, 96, 3, stride=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b3 = self.branch3x3dbl_3(self.branch3x3dbl_2(self.branch3x3dbl_1(x)))
        return torch.cat([self.branch3x3(x), b3, F.max_pool2d(x, kernel_size=3, stride=2)], 1)


class _BlockC(nn.Module):
    """17 x 17 block with factorised 7x7 convolutions (``Mixed_6b..e``) -> 768 channels."""

    def __init__(self, c_in: int, c7: int) -> None:
        super().__init__()
        self.branch1x1 = _ConvBN(c_in, 192, 1)
        self.branch7x7_1 = _ConvBN(c_in, c7, 1)
        self.branch7x7_2 = _ConvBN(c7, c7, (1, 7), padding=(0, 3))
        self.branch7x7_3 = _ConvBN(c7, 192, (7, 1), padding=(3, 0))
        self.branch7x7dbl_1 = _ConvBN(c_in, c7, 1)
        self.branch7x7dbl_2 = _ConvBN(c7, c7, (7, 1), padding=(3, 0))
        self.branch7x7dbl_3 = _ConvBN(c7, c7, (1, 7), padding=(0, 3))
        self.branch7x7dbl_4 = _ConvBN(c7, c7, (7, 1), padding=(3, 0))
        self.branch7x7dbl_5 = _ConvBN(c7, 192, (1, 7), padding=(0, 3))
        self.branch_pool = _ConvBN(c_in, 192, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b7 = self.branch7x7_3(self.branch7x7_2(self.branch7x7_1(x)))
        bd = x
        for layer in (self.branch7x7dbl_1, self.branch7x7dbl_2, self.branch7x7dbl_3,
                      self.branch7x7dbl_4, self.branch7x7dbl_5):
            bd = layer(bd)
        return torch.cat([self.branch1x1(x), b7, bd, self.branch_pool(avg_pool_no_pad(x))], 1)


class _BlockD(nn.Module):
    """Grid reduction 17 -> 8 (``Mixed_7a``) -> 1280 channels."""

    def __init__(self, c_in: int) -> None:
        super().__init__()
        self.branch3x3_1 = _ConvBN(c_in, 192, 1)
        self.branch3x3_2 = _ConvBN(192, 320, 3, stride=2)
        self.branch7x7x3_1 = _ConvBN(c_in, 192, 1)
        self.branch7x7x3_2 = _ConvBN(192, 192, (1, 7), padding=(0, 3))
        self.branch7x7x3_3 = _ConvBN(192, 192, (7, 1), padding=(3, 0))
        self.branch7x7x3_4 = _ConvBN(192, 192, 3, stride=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b3 = self.branch3x3_2(self.branch3x3_1(x))
        b7 = self.branch7x7x3_4(self.branch7x7x3_3(self.branch7x7x3_2(self.branch7x7x3_1(x))))
        return torch.cat([b3, b7, F.max_pool2d(x, kernel_size=3, stride=2)], 1)


class _BlockE(nn.Module):
    """8 x 8 block with split 1x3 / 3x1 outputs (``Mixed_7b/c``) -> 2048 channels.

    ``max_pool``: the pool branch of the FID graph's *last* block (``Mixed_7c``) max-pools
    (3 x 3, stride 1, padding 1) where ``Mixed_7b`` and the Inception paper average-pool --
    a quirk of the 2015 TensorFlow graph that pytorch-fid reproduces and so do we.
    """

    def __init__(self, c_in: int, max_pool: bool) -> None:
        super().__init__()
        self.max_pool = max_pool
        self.branch1x1 = _ConvBN(c_in, 320, 1)
        self.branch3x3_1 = _ConvBN(c_in, 384, 1)
        self.branch3x3_2a = _ConvBN(384, 384, (1, 3), padding=(0, 1))
        self.branch3x3_2b = _ConvBN(384, 384, (3, 1), padding=(1, 0))
        self.branch3x3dbl_1 = _ConvBN(c_in, 448, 1)
        self.branch3x3dbl_2 = _ConvBN(448, 384, 3, padding=1)
        self.branch3x3dbl_3a = _ConvBN(384, 384, (1, 3), padding=(0, 1))
        self.branch3x3dbl_3b = _ConvBN(384, 384, (3, 1), padding=(1, 0))
        self.branch_pool = _ConvBN(c_in, 192, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b3 = self.branch3x3_1(x)
        b3 = torch.cat([self.branch3x3_2a(b3), self.branch3x3_2b(b3)], 1)
        bd = self.branch3x3dbl_2(self.branch3x3dbl_1(x))
        bd = torch.cat([self.branch3x3dbl_3a(bd), self.branch3x3dbl_3b(bd)], 1)
        pooled = F.max_pool2d(x, kernel_size=3, stride=1, padding=1) if self.max_pool else avg_pool_no_pad(x)
        return torch.cat([self.branch1x1(x), b3, bd, self.branch_pool(pooled)], 1)


class InceptionFeatures(FeatureExtractor):
    """The FID Inception-v3, 2048-d ``pool3`` features.

    Module names follow torchvision's ``Inception3`` without the auxiliary classifier, with the
    1008-way ``fc`` of the 2015 TensorFlow graph, so :meth:`state_dict` has exactly the keys and
    shapes of pytorch-fid's ``pt_inception-2015-12-05-6726825d.pth`` (23,850,960 parameters:
    torchvision's documented 27,161,264 minus the 3,326,696 of ``AuxLogits``, plus 8 more
    classes in ``fc``). ``fc`` is kept only so the file loads strictly; it is not used.

    The forward pass is pytorch-fid's default: bilinear resize to 299 x 299
    (``align_corners=False``, no antialiasing), ``2 x - 1``, the stem with two 3 x 3 / 2
    max-pools, ``Mixed_5b`` .. ``Mixed_7c`` with the FID graph's pooling (average pools that do
    not count padding, a max pool in ``Mixed_7c``), global average pool.

    A fresh instance is randomly initialised (PyTorch's default init; useful only for tests);
    load the weights with :meth:`from_weights` or :func:`make_feature_extractor`.
    """

    default_batch_size = 32

    def __init__(self) -> None:
        super().__init__()
        self.name = "inception"
        self.dim = 2048
        self.Conv2d_1a_3x3 = _ConvBN(3, 32, 3, stride=2)
        self.Conv2d_2a_3x3 = _ConvBN(32, 32, 3)
        self.Conv2d_2b_3x3 = _ConvBN(32, 64, 3, padding=1)
        self.Conv2d_3b_1x1 = _ConvBN(64, 80, 1)
        self.Conv2d_4a_3x3 = _ConvBN(80, 192, 3)
        self.Mixed_5b = _BlockA(192, pool_features=32)
        self.Mixed_5c = _BlockA(256, pool_features=64)
        self.Mixed_5d = _BlockA(288, pool_features=64)
        self.Mixed_6a = _BlockB(288)
        self.Mixed_6b = _BlockC(768, c7=128)
        self.Mixed_6c = _BlockC(768, c7=160)
        self.Mixed_6d = _BlockC(768, c7=160)
        self.Mixed_6e = _BlockC(768, c7=192)
        self.Mixed_7a = _BlockD(768)
        self.Mixed_7b = _BlockE(1280, max_pool=False)
        self.Mixed_7c = _BlockE(2048, max_pool=True)
        self.fc = nn.Linear(2048, 1008)
        self.eval()
        self.requires_grad_(False)

    def train(self, mode: bool = True) -> InceptionFeatures:
        # batch norm must keep the pretrained statistics: the extractor never trains
        return super().train(False)

    def features(self, images: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(images, size=(299, 299), mode="bilinear", align_corners=False)
        x = 2.0 * x - 1.0
        x = self.Conv2d_2b_3x3(self.Conv2d_2a_3x3(self.Conv2d_1a_3x3(x)))
        x = F.max_pool2d(x, kernel_size=3, stride=2)
        x = self.Conv2d_4a_3x3(self.Conv2d_3b_1x1(x))
        x = F.max_pool2d(x, kernel_size=3, stride=2)
        for block in (self.Mixed_5b, self.Mixed_5c, self.Mixed_5d, self.Mixed_6a, self.Mixed_6b, self.Mixed_6c,
                      self.Mixed_6d, self.Mixed_6e, self.Mixed_7a, self.Mixed_7b, self.Mixed_7c):
            x = block(x)
        return x.mean(dim=(2, 3))

    @classmethod
    def from_weights(cls, path: str | Path, device: torch.device | str = "cpu") -> InceptionFeatures:
        """The network with pytorch-fid's weights read from ``path`` (never downloaded)."""
        state = load_inception_state_dict(path)  # checked before building the real network
        net = cls()
        net.load_state_dict(state)
        return net.to(device)


def _missing_weights_message(reason: str) -> str:
    return (f"{reason}. The 'inception' feature space (FID comparable with published numbers) needs "
            f"pytorch-fid's Inception weights file {INCEPTION_WEIGHTS_FILE}; anerf never downloads it. "
            f"Get it from {INCEPTION_WEIGHTS_URL} and pass its path with --inception-weights PATH "
            f"(or weights=PATH in Python), or set the environment variable {INCEPTION_WEIGHTS_ENV}=PATH. "
            "Without it, use the offline feature space 'random-conv' (not comparable with published FIDs).")


def _first(names: set[str], n: int = 5) -> str:
    items = sorted(names)
    more = f", ... ({len(items) - n} more)" if len(items) > n else ""
    return ", ".join(items[:n]) + more


def load_inception_state_dict(path: str | Path, net: InceptionFeatures | None = None) -> dict[str, torch.Tensor]:
    """Read and check a state dict for :class:`InceptionFeatures` (CPU tensors).

    Accepts a plain state dict or one wrapped as ``{"state_dict": ...}``; a ``module.`` prefix
    (DataParallel) is stripped. ``num_batches_tracked`` entries may be absent.

    Raises:
        InceptionWeightsError: the file does not exist, is not a torch state dict, or its keys /
            shapes differ from the network's (the first missing, unexpected and mismatched keys
            are named).
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise InceptionWeightsError(_missing_weights_message(f"Inception weights file {p} does not exist"))
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for foreign files (pickle, zip, runtime)
        raise InceptionWeightsError(f"{p} is not a readable torch weights file ({type(exc).__name__}: {exc})") from exc
    if isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in obj.items()):
        raise InceptionWeightsError(f"{p} does not hold a state dict (a mapping of names to tensors)")
    state = {k.removeprefix("module."): v for k, v in obj.items()}
    if net is None:
        with torch.device("meta"):  # keys and shapes only: no memory, no initialisation
            net = InceptionFeatures()
    expected = net.state_dict()
    optional = {k for k in expected if k.endswith("num_batches_tracked")}
    missing = set(expected) - set(state) - optional
    unexpected = set(state) - set(expected)
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing keys ({_first(missing)})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected keys ({_first(unexpected)})")
        raise InceptionWeightsError(
            f"{p} does not fit the FID Inception-v3 network: {'; '.join(parts)}. "
            f"Expected pytorch-fid's {INCEPTION_WEIGHTS_FILE} ({INCEPTION_WEIGHTS_URL}).")
    wrong = {k: (tuple(state[k].shape), tuple(v.shape)) for k, v in expected.items()
             if k in state and state[k].shape != v.shape}
    if wrong:
        first = "; ".join(f"{k}: file {a}, network {b}" for k, (a, b) in sorted(wrong.items())[:5])
        raise InceptionWeightsError(f"{p} has {len(wrong)} tensors of the wrong shape ({first}). "
                                    f"Expected pytorch-fid's {INCEPTION_WEIGHTS_FILE}.")
    for k in optional - set(state):
        state[k] = torch.zeros((), dtype=torch.long)
    return state


# ---------------------------------------------------------------------------------------------
# factory
# ---------------------------------------------------------------------------------------------
def make_feature_extractor(
    name: str,
    *,
    weights: str | Path | None = None,
    device: torch.device | str = "cpu",
    **options: Any,
) -> FeatureExtractor:
    """Build a feature extractor of :data:`FEATURE_SPACES` on ``device``.

    Args:
        name: ``"inception"``, ``"random-conv"``, ``"pixels"`` or ``"chairs"``.
        weights: ``"inception"``: path of ``pt_inception-2015-12-05-6726825d.pth``; when
            ``None`` the environment variable ``ANERF_INCEPTION_WEIGHTS`` is used; with neither
            an :class:`InceptionWeightsError` says where to get the file. ``"chairs"``: the file
            of ``anerf make-chair-features`` (else ``ANERF_CHAIR_FEATURES``; with neither a
            :class:`~anerf.eval.chair_features.ChairFeaturesWeightsError` says how to make it).
            Never downloads.
        device: where the network runs and the features come back.
        **options: constructor options: ``seed``, ``input_size``, ``channels`` for
            ``"random-conv"``; ``size`` for ``"pixels"``.

    Raises:
        ValueError: unknown name or options; :class:`InceptionWeightsError` /
            ``ChairFeaturesWeightsError`` (both ``ValueError``) for the weights.
    """
    key = str(name).lower().replace("_", "-")
    if key not in FEATURE_SPACES:
        raise ValueError(f"unknown feature space {name!r}; choose one of {', '.join(FEATURE_SPACES)}")
    if weights is not None and key not in ("inception", "chairs"):
        raise ValueError(f"weights are only used by the 'inception' and 'chairs' feature spaces, not {key!r}")
    try:
        if key == "inception":
            if options:
                raise ValueError(f"the 'inception' feature space takes no options, got {sorted(options)}")
            path = weights if weights is not None else os.environ.get(INCEPTION_WEIGHTS_ENV) or None
            if path is None:
                raise InceptionWeightsError(_missing_weights_message("No Inception weights were given"))
            return InceptionFeatures.from_weights(path, device=device)
        if key == "chairs":
            from anerf.eval.chair_features import CHAIR_FEATURES_ENV, ChairFeaturesWeightsError, load_chair_features

            if options:
                raise ValueError(f"the 'chairs' feature space takes no options, got {sorted(options)}")
            path = weights if weights is not None else os.environ.get(CHAIR_FEATURES_ENV) or None
            if path is None:
                raise ChairFeaturesWeightsError(
                    "No chair-features weights were given. The 'chairs' feature space needs the weights file "
                    "made by `anerf make-chair-features --out PATH`; pass it with --feature-weights PATH "
                    f"(or weights=PATH in Python), or set the environment variable {CHAIR_FEATURES_ENV}=PATH. "
                    "Nothing is downloaded.")
            return load_chair_features(path, device=device)
        if key == "random-conv":
            return RandomConvFeatures(**options).to(device)
        return PixelFeatures(**options).to(device)
    except TypeError as exc:  # unknown keyword options
        raise ValueError(f"bad options for feature space {key!r}: {exc}") from exc
