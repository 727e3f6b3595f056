"""The 3D Chairs renders (Aubry et al., CVPR 2014): poses from file names, and their camera prior.

Layout: ``rendered_chairs/<model>/renders/image_NNN_pPPP_tTTT_rRRR.png`` with

* ``NNN`` the view index,
* ``PPP`` the elevation (pitch) in degrees above the ground plane,
* ``TTT`` the azimuth (theta) in degrees, stored truncated to whole degrees
  (``t011`` is 360/31 = 11.61 deg); ``snap_to_prior=True`` restores the exact grid value,
* ``RRR`` the camera distance, in the file's (unpublished) units -- every render has ``r096``.

Poses (our conventions: world z up, OpenCV camera axes, camera-to-world): the camera centre is
``d * (cos(el) cos(az), cos(el) sin(az), sin(el))`` -- azimuth measured in the ground plane from
+x towards +y (counter-clockwise seen from above), elevation up from that plane -- and it looks at
the origin with world +z as image up (:func:`~anerf.geometry.look_at.look_at`). Whether the
dataset's azimuth 0 faces the chair's front is a property of the models; ``azimuth_offset_deg``
rotates the whole set.

Camera prior: 31 azimuths ``k * 360 / 31``, ``k = 0..30`` (360 excluded) x 2 elevations (20 and
30 deg), one fixed distance: 62 views per chair. The field of view is not published;
:data:`CHAIRS3D_FOV_DEG` (Blender's default 50 mm lens on a 36 mm sensor) is an assumption to be
calibrated, as is the distance unit (pass ``distance_scale`` to bring ``r096`` to scene units).
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Sequence

import torch

from anerf.data.parsers.errors import DatasetError, DatasetWarning
from anerf.data.parsers.scene import ParsedScene, read_image_size
from anerf.geometry.cameras import Cameras, Intrinsics
from anerf.geometry.look_at import look_at
from anerf.geometry.poses import PoseSampler, register_pose_sampler, spherical_to_cartesian
from anerf.geometry.random import rand

__all__ = [
    "CHAIRS3D_IMAGE_SIZE", "CHAIRS3D_FOV_DEG", "CHAIRS3D_DISTANCE",
    "Chairs3DCameraPrior", "chairs3d_camera_prior", "Chairs3DPriorSampler",
    "chairs3d_pose", "parse_chairs3d_filename", "parse_chairs3d",
]

#: Size of the dataset's renders (square).
CHAIRS3D_IMAGE_SIZE = 600
#: Default full field of view in degrees: 2 atan(18 / 50), Blender's default camera (an assumption).
CHAIRS3D_FOV_DEG = math.degrees(2.0 * math.atan(18.0 / 50.0))
#: The distance every render's file name carries (``r096``), in file units.
CHAIRS3D_DISTANCE = 96.0

_NAME = re.compile(r"image_(\d+)_p(-?\d+)_t(-?\d+)_r(\d+)\.png", re.IGNORECASE)


def chairs3d_pose(
    elevation_deg: torch.Tensor | float,
    azimuth_deg: torch.Tensor | float,
    distance: torch.Tensor | float,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Camera-to-world poses ``(..., 4, 4)`` (OpenCV axes) on a sphere, looking at the origin, z up.

    Args:
        elevation_deg, azimuth_deg, distance: broadcastable ``(...)``; azimuth from +x towards +y.
    """
    el = torch.deg2rad(torch.as_tensor(elevation_deg, dtype=torch.float64))
    az = torch.deg2rad(torch.as_tensor(azimuth_deg, dtype=torch.float64))
    d = torch.as_tensor(distance, dtype=torch.float64)
    el, az, d = torch.broadcast_tensors(el, az, d)
    eye = d[..., None] * torch.stack([el.cos() * az.cos(), el.cos() * az.sin(), el.sin()], -1)
    return look_at(eye, up=(0.0, 0.0, 1.0)).to(dtype)


@dataclass(frozen=True)
class Chairs3DCameraPrior:
    """The discrete viewpoint set of the 3D Chairs renders.

    Attributes:
        elevations_deg: elevations in degrees (20, 30).
        n_azimuths: azimuths ``k * 360 / n`` for ``k = 0 .. n - 1`` (31).
        distance: camera distance in scene units.
        azimuth_offset_deg: added to every azimuth.
    """

    elevations_deg: tuple[float, ...] = (20.0, 30.0)
    n_azimuths: int = 31
    distance: float = CHAIRS3D_DISTANCE
    azimuth_offset_deg: float = 0.0

    @property
    def azimuths_deg(self) -> torch.Tensor:
        """``(n_azimuths,)`` float64 azimuths in degrees."""
        return torch.arange(self.n_azimuths, dtype=torch.float64) * (360.0 / self.n_azimuths) + self.azimuth_offset_deg

    def __len__(self) -> int:
        return len(self.elevations_deg) * self.n_azimuths

    def angles(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(elevation_deg (V,), azimuth_deg (V,))`` of all ``V = 62`` views, elevation-major."""
        el = torch.tensor(self.elevations_deg, dtype=torch.float64)
        el, az = torch.meshgrid(el, self.azimuths_deg, indexing="ij")
        return el.reshape(-1), az.reshape(-1)

    def poses(self, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """``(V, 4, 4)`` camera-to-world poses of all views."""
        el, az = self.angles()
        return chairs3d_pose(el, az, self.distance, dtype=dtype)

    def snap_azimuth(self, azimuth_deg: torch.Tensor) -> torch.Tensor:
        """The nearest grid azimuth (undoes the file names' truncation to whole degrees)."""
        step = 360.0 / self.n_azimuths
        k = torch.round((azimuth_deg - self.azimuth_offset_deg) / step)
        return k * step + self.azimuth_offset_deg


def chairs3d_camera_prior(distance: float = CHAIRS3D_DISTANCE, azimuth_offset_deg: float = 0.0) -> Chairs3DCameraPrior:
    """The 3D Chairs viewpoint prior: 31 azimuths x elevations {20, 30} deg at one ``distance``."""
    return Chairs3DCameraPrior(distance=float(distance), azimuth_offset_deg=float(azimuth_offset_deg))


class Chairs3DPriorSampler(PoseSampler):
    """Uniform camera poses from the 3D Chairs prior; registered as ``make_pose_sampler("chairs3d")``.

    ``mode="discrete"`` draws one of the ``len(elevations) * n_azimuths`` (62) dataset views
    uniformly -- by default running through random permutations of the views (``replace=False``:
    no repeats while ``n <= 62``, what a prepared dataset wants; each draw is still uniform), or
    i.i.d. with ``replace=True``;
    ``"continuous"`` draws the azimuth uniformly in ``[0, 2 pi)`` and the elevation uniformly
    between the lowest and highest prior elevation (the smooth relaxation a 3D-aware GAN's pose
    prior usually wants).

    Options follow :class:`~anerf.geometry.poses.PoseSampler` (angles in **radians**, JSON values,
    ``describe()`` round-trips). ``radius`` is the camera distance, by default the file names'
    :data:`CHAIRS3D_DISTANCE`; pass scene units (e.g. ``radius=2.5``) for normalised objects.

    Args:
        mode: ``"discrete"`` or ``"continuous"``.
        elevations: prior elevations in radians (20 and 30 degrees).
        n_azimuths: azimuths ``azimuth_offset + 2 pi k / n_azimuths``, ``k = 0 .. n - 1``.
        azimuth_offset: radians added to every azimuth.
        replace: discrete mode only, see above.
        prior: a :class:`Chairs3DCameraPrior` (degrees) overriding ``elevations``, ``n_azimuths``,
            ``azimuth_offset`` and, unless given, ``radius``.
        **common: ``radius``, ``target``, ``up``, ``radius_uniform_volume`` of ``PoseSampler``.
    """

    name = "chairs3d"

    def __init__(self, mode: Literal["discrete", "continuous"] = "discrete",
                 elevations: Sequence[float] = (math.radians(20.0), math.radians(30.0)),
                 n_azimuths: int = 31, azimuth_offset: float = 0.0, replace: bool = False, *,
                 prior: Chairs3DCameraPrior | None = None, **common: Any) -> None:
        if prior is not None:
            elevations = [math.radians(e) for e in prior.elevations_deg]
            n_azimuths = prior.n_azimuths
            azimuth_offset = math.radians(prior.azimuth_offset_deg)
            common.setdefault("radius", prior.distance)
        common.setdefault("radius", CHAIRS3D_DISTANCE)
        super().__init__(**common)
        where = type(self).__name__
        if mode not in ("discrete", "continuous"):
            raise ValueError(f"{where}: option 'mode' must be 'discrete' or 'continuous', got {mode!r}")
        try:
            els = [float(e) for e in elevations]
        except (TypeError, ValueError):
            raise ValueError(f"{where}: option 'elevations' must be a list of angles, got {elevations!r}") from None
        if not els or not all(math.isfinite(e) and abs(e) <= math.pi / 2 for e in els):
            raise ValueError(f"{where}: option 'elevations' must be non-empty angles in [-pi/2, pi/2] "
                             f"(radians), got {elevations!r}")
        if isinstance(n_azimuths, bool) or int(n_azimuths) != n_azimuths or n_azimuths < 1:
            raise ValueError(f"{where}: option 'n_azimuths' must be a positive integer, got {n_azimuths!r}")
        if not isinstance(azimuth_offset, (int, float)) or not math.isfinite(azimuth_offset):
            raise ValueError(f"{where}: option 'azimuth_offset' must be a finite number, got {azimuth_offset!r}")
        self.mode = mode
        self.elevations = tuple(els)
        self.n_azimuths = int(n_azimuths)
        self.azimuth_offset = float(azimuth_offset)
        self.replace = bool(replace)

    @property
    def prior(self) -> Chairs3DCameraPrior:
        """The discrete view set in degrees (distance: the mean of a radius range)."""
        r = self.radius if isinstance(self.radius, float) else sum(self.radius) / 2.0
        return Chairs3DCameraPrior(tuple(math.degrees(e) for e in self.elevations), self.n_azimuths, r,
                                   math.degrees(self.azimuth_offset))

    def grid_angles(self, dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
        """``(elevation (V,), azimuth (V,))`` radians of the discrete views, elevation-major."""
        el = torch.tensor(self.elevations, dtype=torch.float64)
        az = torch.arange(self.n_azimuths, dtype=torch.float64) * (2.0 * math.pi / self.n_azimuths)
        el, az = torch.meshgrid(el, az + self.azimuth_offset, indexing="ij")
        return el.reshape(-1).to(dtype), az.reshape(-1).to(dtype)

    def sample_angles(self, n: int, generator: torch.Generator | None = None, *,
                      dtype: torch.dtype = torch.float64,
                      device: torch.device | str | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(elevation (n,), azimuth (n,))`` in radians."""
        if device is None:
            device = generator.device if generator is not None else torch.device("cpu")
        if self.mode == "discrete":
            el, az = self.grid_angles(dtype)
            v = el.numel()
            gen_device = generator.device if generator is not None else torch.device("cpu")
            if self.replace:
                idx = torch.randint(v, (n,), generator=generator, device=gen_device)
            else:
                perms = [torch.randperm(v, generator=generator, device=gen_device) for _ in range(-(-n // v))]
                idx = torch.cat(perms)[:n] if perms else torch.zeros(0, dtype=torch.long)
            idx = idx.cpu()
            return el[idx].to(device), az[idx].to(device)
        lo, hi = min(self.elevations), max(self.elevations)
        el = lo + (hi - lo) * rand(n, generator, device, dtype)
        az = self.azimuth_offset + 2.0 * math.pi * rand(n, generator, device, dtype)
        return el, az

    def _offsets(self, n, generator, dtype, device):
        el, az = self.sample_angles(n, generator, dtype=dtype, device=device)
        return self._scaled(spherical_to_cartesian(az, el), generator, dtype, device)

    def _extra_options(self) -> dict[str, Any]:
        return {"mode": self.mode, "elevations": list(self.elevations), "n_azimuths": self.n_azimuths,
                "azimuth_offset": self.azimuth_offset, "replace": self.replace}


# This module owns the name; overwrite keeps a module reload from failing.
register_pose_sampler("chairs3d", Chairs3DPriorSampler, overwrite=True)


def parse_chairs3d_filename(name: str) -> tuple[int, float, float, float] | None:
    """``(view_index, elevation_deg, azimuth_deg, distance)`` from ``image_NNN_pPPP_tTTT_rRRR.png``, else ``None``."""
    m = _NAME.fullmatch(name)
    if m is None:
        return None
    return int(m.group(1)), float(m.group(2)), float(m.group(3)), float(m.group(4))


def _model_dirs(root: Path, models: Sequence[str] | None) -> list[Path]:
    if (root / "renders").is_dir():  # a single model folder
        return [root]
    if (root / "rendered_chairs").is_dir():
        root = root / "rendered_chairs"
    if models is None:
        return sorted(d for d in root.iterdir() if (d / "renders").is_dir())
    out = []
    for m in models:
        if not (root / m / "renders").is_dir():
            raise DatasetError(root / m / "renders", "model render folder does not exist")
        out.append(root / m)
    return out


def parse_chairs3d(
    root: str | Path,
    models: Sequence[str] | None = None,
    *,
    fov_deg: float = CHAIRS3D_FOV_DEG,
    image_size: int | tuple[int, int] | None = None,
    distance_scale: float = 1.0,
    azimuth_offset_deg: float = 0.0,
    snap_to_prior: bool = False,
    strict: bool = False,
    dtype: torch.dtype = torch.float32,
) -> ParsedScene:
    """Parse a 3D Chairs tree: one camera per render of every (selected) model.

    Args:
        root: ``rendered_chairs/``, its parent, or a single ``<model>/`` folder.
        models: model folder names to keep (default: all, sorted).
        fov_deg: full field of view (square images), edge to edge; see :data:`CHAIRS3D_FOV_DEG`.
        image_size: camera size ``W`` (square) or ``(W, H)``; default: the first render's size.
            Renders of another size with the same aspect are resized on load.
        distance_scale: multiplies the file names' distance (``r096`` -> ``96 * distance_scale``).
        azimuth_offset_deg: added to every azimuth.
        snap_to_prior: replace the truncated whole-degree azimuths by the exact ``k * 360 / 31``.
        strict: raise on file names that do not match the pattern instead of skipping them.
        dtype: floating dtype of the cameras.

    Returns:
        A :class:`ParsedScene` with ``names`` ``"<model>/<stem>"`` and ``view_data`` holding per view
        ``model`` (list of str), ``view_index`` (list of int) and float64 ``(B,)`` tensors
        ``elevation_deg``, ``azimuth_deg``, ``distance``; ``metadata["models"]`` lists the models.

    Raises:
        DatasetError: no renders, a missing requested model, or (``strict``) a bad file name.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(root, "folder does not exist")
    records: list[tuple[str, Path, int, float, float, float]] = []
    bad: list[Path] = []
    model_dirs = _model_dirs(root, models)
    for mdir in model_dirs:
        for f in sorted((mdir / "renders").iterdir()):
            if f.name.startswith(".") or not f.is_file():
                continue
            parsed = parse_chairs3d_filename(f.name)
            if parsed is None:
                if strict:
                    raise DatasetError(f, "file name does not match image_NNN_pPPP_tTTT_rRRR.png", field="file name")
                bad.append(f)
                continue
            records.append((mdir.name, f, *parsed))
    if bad:
        shown = ", ".join(str(p) for p in bad[:10]) + (f", ... ({len(bad) - 10} more)" if len(bad) > 10 else "")
        warnings.warn(f"{root}: skipped {len(bad)} files whose names do not match "
                      f"image_NNN_pPPP_tTTT_rRRR.png: {shown}", DatasetWarning, stacklevel=2)
    if not records:
        raise DatasetError(root, "no renders named image_NNN_pPPP_tTTT_rRRR.png under <model>/renders/")

    if image_size is None:
        width, height = read_image_size(records[0][1])
    elif isinstance(image_size, int):
        width = height = image_size
    else:
        width, height = image_size

    prior = chairs3d_camera_prior(azimuth_offset_deg=azimuth_offset_deg)
    elevation = torch.tensor([r[3] for r in records], dtype=torch.float64)
    azimuth = torch.tensor([r[4] for r in records], dtype=torch.float64) + azimuth_offset_deg
    if snap_to_prior:
        azimuth = prior.snap_azimuth(azimuth)
    distance = torch.tensor([r[5] for r in records], dtype=torch.float64) * distance_scale
    c2w = chairs3d_pose(elevation, azimuth, distance, dtype=dtype)
    used = {r[0] for r in records}
    intr = Intrinsics.from_fov(math.radians(fov_deg), width, height, batch=len(records), dtype=dtype)
    return ParsedScene(
        cameras=Cameras(intr, c2w),
        image_paths=[r[1] for r in records],
        names=[f"{r[0]}/{r[1].stem}" for r in records],
        source=root,
        metadata={"format": "chairs3d", "models": [d.name for d in model_dirs if d.name in used],
                  "fov_deg": fov_deg, "distance_scale": distance_scale, "skipped_files": bad},
        view_data={"model": [r[0] for r in records], "view_index": [r[2] for r in records],
                   "elevation_deg": elevation, "azimuth_deg": azimuth, "distance": distance},
    )
